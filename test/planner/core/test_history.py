"""Ego history from synthetic odometry, and the node's odometry buffer."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offemma_msgs_py import EgoState
from offemma_planner import EgoHistory, OdometryBuffer, build_history


def arc_odometry(t0: float, t1: float, rate_hz: float, speed: float,
                 yaw_rate: float) -> list[EgoState]:
    """Constant speed and yaw rate: the exact states of a circular drive."""
    states = []
    n = round((t1 - t0) * rate_hz)
    for i in range(n + 1):
        t = t0 + i / rate_hz
        yaw = yaw_rate * (t - t0)
        if yaw_rate:
            r = speed / yaw_rate
            x, y = r * math.sin(yaw), r * (1 - math.cos(yaw))
        else:
            x, y = speed * (t - t0), 0.0
        wrapped = math.atan2(math.sin(yaw), math.cos(yaw))
        states.append(EgoState(stamp=t, x=x, y=y, yaw=wrapped, speed=speed, yaw_rate=yaw_rate))
    return states


def test_constant_drive_gives_exact_values() -> None:
    states = arc_odometry(100.0, 110.0, 50.0, speed=2.0, yaw_rate=0.2)
    history = build_history(states, 108.0, step_s=1.0, steps=5)
    assert history.complete
    assert history.times == (-4.0, -3.0, -2.0, -1.0, 0.0)
    assert history.speeds == pytest.approx((2.0,) * 5)
    assert history.curvatures == pytest.approx((0.1,) * 5)
    assert history.yaw_rates == pytest.approx((0.2,) * 5)
    # yaw unwrapped across +-pi (the drive turns 1.6 rad over 8 s; relative to the stamp)
    assert history.yaws == pytest.approx((-0.8, -0.6, -0.4, -0.2, 0.0), abs=1e-9)


def test_yaw_is_unwrapped_across_pi() -> None:
    states = arc_odometry(0.0, 30.0, 10.0, speed=1.0, yaw_rate=0.5)  # turns past pi often
    history = build_history(states, 20.05, step_s=0.5, steps=9)
    steps = [b - a for a, b in zip(history.yaws, history.yaws[1:], strict=False)]
    assert steps == pytest.approx([0.25] * 8, abs=1e-9)


def test_interpolation_between_samples() -> None:
    states = [EgoState(0.0, 0, 0, 0, 1.0, 0.0), EgoState(2.0, 0, 0, 0, 3.0, 0.3)]
    history = build_history(states, 2.0, step_s=0.5, steps=3)
    assert history.speeds == pytest.approx((2.0, 2.5, 3.0))
    assert history.yaw_rates == pytest.approx((0.15, 0.225, 0.3))
    assert history.curvatures == pytest.approx((0.075, 0.09, 0.1))


def test_low_speed_guard() -> None:
    states = [EgoState(float(t), 0, 0, 0, v, 0.5) for t, v in enumerate((0.0, 0.1, -0.2, 0.29,
                                                                         0.3, -1.0))]
    history = build_history(states, 5.0, step_s=1.0, steps=6, min_speed_mps=0.3)
    assert history.curvatures == pytest.approx((0.0, 0.0, 0.0, 0.0, 0.5 / 0.3, -0.5))


def test_samples_before_odometry_are_absent() -> None:
    states = arc_odometry(10.0, 12.5, 20.0, speed=1.0, yaw_rate=0.0)
    history = build_history(states, 12.5, step_s=1.0, steps=5)
    assert not history.complete
    assert history.times == (-2.0, -1.0, 0.0)
    assert len(history.speeds) == len(history.curvatures) == 3
    only_before = build_history(states, 9.0, steps=3, tolerance_s=0.1)
    assert only_before.empty and not only_before.complete


def test_gaps_are_interpolated_unless_limited() -> None:
    states = [EgoState(0.0, 0, 0, 0, 1.0, 0.0), EgoState(0.5, 0, 0, 0, 1.0, 0.0),
              EgoState(3.5, 0, 0, 0, 4.0, 0.0), EgoState(4.0, 0, 0, 0, 4.0, 0.0)]
    history = build_history(states, 4.0, step_s=1.0, steps=5)
    assert history.complete
    assert history.speeds == pytest.approx((1.0, 1.5, 2.5, 3.5, 4.0))
    limited = build_history(states, 4.0, step_s=1.0, steps=5, max_gap_s=1.0)
    assert not limited.complete
    assert limited.times == (-4.0, 0.0)


def test_stamp_beyond_odometry_raises() -> None:
    states = arc_odometry(0.0, 5.0, 10.0, speed=1.0, yaw_rate=0.0)
    build_history(states, 5.05)  # within the tolerance: the newest state's values
    with pytest.raises(ValueError, match='after the newest odometry'):
        build_history(states, 5.5)
    with pytest.raises(ValueError, match='no odometry'):
        build_history([], 1.0)


def test_bad_arguments_and_non_finite_states() -> None:
    states = arc_odometry(0.0, 5.0, 10.0, speed=1.0, yaw_rate=0.0)
    with pytest.raises(ValueError, match='step_s'):
        build_history(states, 5.0, step_s=0.0)
    with pytest.raises(ValueError, match='steps'):
        build_history(states, 5.0, steps=0)
    with pytest.raises(ValueError, match='stamp'):
        build_history(states, math.nan)
    poisoned = [*states, EgoState(4.5, math.nan, 0, 0, 99.0, 0.0)]
    assert build_history(poisoned, 5.0).speeds == pytest.approx((1.0,) * 5)


def test_unsorted_input_is_sorted() -> None:
    states = arc_odometry(0.0, 5.0, 10.0, speed=2.0, yaw_rate=0.1)
    forward = build_history(states, 5.0)
    backward = build_history(list(reversed(states)), 5.0)
    assert forward == backward


def test_buffer_bounds_sorts_and_rejects() -> None:
    buffer = OdometryBuffer(duration_s=2.0)
    assert not buffer.covers(0.0)
    states = arc_odometry(0.0, 5.0, 10.0, speed=1.0, yaw_rate=0.0)
    assert buffer.extend(reversed(states[10:30])) == 20  # out of order: inserted in place
    stamps = [s.stamp for s in buffer.states()]
    assert stamps == sorted(stamps)
    assert buffer.extend(states[30:]) == len(states) - 30
    assert not buffer.add(states[0])  # older than the window: refused, nothing lost
    assert buffer.latest_stamp == pytest.approx(5.0)
    assert buffer.earliest_stamp == pytest.approx(3.0)
    assert len(buffer) == 21
    assert not buffer.add(EgoState(4.0, 0, 0, math.inf, 1.0, 0.0))
    assert not buffer.add(EgoState(1.0, 0, 0, 0, 1.0, 0.0))  # older than the window
    assert len(buffer) == 21
    assert buffer.add(EgoState(5.0, 0, 0, 0, 7.0, 0.0))  # same stamp: replaces
    assert len(buffer) == 21 and buffer.states()[-1].speed == 7.0
    assert buffer.covers(5.05) and not buffer.covers(5.5)
    assert buffer.history(5.0, step_s=0.5, steps=3).speeds == pytest.approx((1.0, 1.0, 7.0))
    buffer.reset()
    assert len(buffer) == 0 and buffer.latest_stamp is None
    with pytest.raises(ValueError, match='duration_s'):
        OdometryBuffer(0.0)


def test_buffer_history_equals_the_history_of_all_states() -> None:
    states = arc_odometry(0.0, 30.0, 50.0, speed=2.0, yaw_rate=0.3)
    buffer = OdometryBuffer(duration_s=60.0)
    buffer.extend(states)
    for stamp in (0.0, 3.5, 17.26, 30.0):
        for step_s, steps in ((1.0, 5), (0.3, 11), (5.0, 3)):
            assert buffer.history(stamp, step_s, steps) == build_history(states, stamp, step_s,
                                                                          steps)


def test_buffer_history_of_states_added_out_of_order_equals_build_history() -> None:
    # the buffer's history skips build_history's filtering and sorting: add must have kept
    # its states finite and in stamp order, whatever order they came in
    states = arc_odometry(0.0, 12.0, 50.0, speed=2.0, yaw_rate=0.3)
    shuffled = states[1::2] + states[::2]
    nan = EgoState(stamp=6.01, x=math.nan, y=0.0, yaw=0.0, speed=1.0, yaw_rate=0.0)
    buffer = OdometryBuffer(duration_s=60.0)
    buffer.extend([*shuffled, nan])
    assert [s.stamp for s in buffer.states()] == sorted(s.stamp for s in states)
    for stamp in (2.0, 6.0, 9.37, 12.0):
        assert buffer.history(stamp, 1.0, 5) == build_history([*shuffled, nan], stamp, 1.0, 5)


def test_history_fields_must_line_up() -> None:
    with pytest.raises(ValueError, match='one speed and curvature per time'):
        EgoHistory((0.0,), (1.0, 2.0), (0.0,), True)
    with pytest.raises(ValueError, match='yaws'):
        EgoHistory((0.0,), (1.0,), (0.0,), True, yaws=(0.0, 1.0))


_STATE = st.builds(EgoState, stamp=st.floats(0, 20), x=st.floats(-1e3, 1e3),
                   y=st.floats(-1e3, 1e3), yaw=st.floats(-10, 10), speed=st.floats(-5, 20),
                   yaw_rate=st.floats(-2, 2))


@settings(max_examples=200, deadline=None)
@given(st.lists(_STATE, max_size=30), st.floats(0, 25), st.floats(0.1, 3.0),
       st.integers(1, 8))
def test_random_odometry_gives_a_consistent_history_or_a_clear_error(
        states: list, stamp: float, step_s: float, steps: int) -> None:
    try:
        history = build_history(states, stamp, step_s, steps)
    except ValueError as exc:
        assert 'odometry' in str(exc)
        return
    assert len(history) <= steps
    assert history.complete == (len(history) == steps)
    assert list(history.times) == sorted(history.times)
    if history.times:
        assert history.times[-1] == 0.0
    assert all(math.isfinite(v) for v in history.speeds + history.curvatures + history.yaws)
    speeds = [s.speed for s in states]
    assert all(min(speeds) - 1e-9 <= v <= max(speeds) + 1e-9 for v in history.speeds)
