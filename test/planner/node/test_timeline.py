"""TimelineGuard: a jump back starts a new epoch, stragglers are dropped, stale plans found."""

from __future__ import annotations

from offemma_planner.node.timeline import Source, TimelineGuard


def test_a_jump_back_beyond_the_tolerance_starts_a_new_epoch_and_forgets_stamps() -> None:
    guard = TimelineGuard(tolerance_s=1.0)
    assert guard.observe(Source.ODOMETRY, 100.0, 0.0) is None
    assert guard.observe(Source.IMAGE, 100.5, 0.0) is None
    assert guard.observe(Source.ODOMETRY, 99.5, 0.0) is None   # within the tolerance
    assert guard.newest(Source.ODOMETRY) == 100.0
    why = guard.observe(Source.ODOMETRY, 10.0, 0.0)
    assert why == 'odometry stamp 100.000 -> 10.000'
    assert guard.epoch == 1
    assert guard.newest(Source.ODOMETRY) == 10.0
    assert guard.newest(Source.IMAGE) is None     # every source starts again


def test_an_epoch_supersedes_frames_of_the_one_before() -> None:
    guard = TimelineGuard(tolerance_s=0.5)
    frame_epoch = guard.epoch
    guard.observe(Source.CLOCK, 50.0, 0.0)
    assert guard.is_current(frame_epoch)
    guard.observe(Source.CLOCK, 1.0, 0.0)
    assert not guard.is_current(frame_epoch)
    assert guard.is_current(guard.epoch)


def test_a_straggler_after_a_clock_jump_is_dropped_only_inside_the_window() -> None:
    guard = TimelineGuard(tolerance_s=1.0, straggler_window_s=2.0)
    guard.observe(Source.CLOCK, 200.0, wall_now=10.0)
    assert not guard.is_straggler(205.0, wall_now=10.0)   # no jump yet: no window
    assert guard.observe(Source.CLOCK, 5.0, wall_now=10.0) == '/clock 200.000 -> 5.000'
    assert guard.is_straggler(199.0, wall_now=11.0)       # ahead of the new clock
    assert not guard.is_straggler(5.5, wall_now=11.0)     # the new run's own stamps
    assert not guard.is_straggler(199.0, wall_now=12.5)   # the window has passed


def test_the_new_runs_messages_ahead_of_its_clock_are_not_stragglers() -> None:
    # a second replay on the same graph: /clock goes back from the old run's end to the new
    # run's start, and the new run sends odometry up to its first frame ahead of /clock
    guard = TimelineGuard(tolerance_s=0.5, straggler_window_s=2.0)
    guard.observe(Source.CLOCK, 1600000009.4, wall_now=10.0)
    guard.observe(Source.CLOCK, 1600000000.0, wall_now=10.0)
    assert not guard.is_straggler(1600000002.1, wall_now=10.5)  # the new run's odometry
    assert guard.is_straggler(1600000009.3, wall_now=10.5)      # the old run's, in flight
    assert guard.is_straggler(1600000009.6, wall_now=10.5)      # sent just before the jump


def test_a_plan_older_than_the_last_published_is_stale_until_a_jump() -> None:
    guard = TimelineGuard(tolerance_s=1.0)
    assert not guard.is_stale(3.0)
    guard.published(3.0)
    assert guard.is_stale(3.0) and guard.is_stale(2.0) and not guard.is_stale(3.1)
    guard.observe(Source.IMAGE, 10.0, 0.0)
    guard.observe(Source.IMAGE, 1.0, 0.0)
    assert not guard.is_stale(2.0)
