"""settle: a plan of a restarted timeline is discarded, one older than a published plan is
stale (one frame in flight only), the rest are published and counted."""

from __future__ import annotations

import numpy as np

from offemma_planner.guard.plan_guard import GuardMode
from offemma_planner.node.frame_slot import Frame
from offemma_planner.node.plan_outcome import Outcome, plan_problems, settle
from offemma_planner.node.stats import NodeStats
from offemma_planner.node.timeline import Source, TimelineGuard
from offemma_planner.planning.guarded_plan import GuardedPlan, GuardTally
from offemma_planner.planning.planner import PlanResult


def guarded(stamp: float, ok: bool = True) -> GuardedPlan:
    plan = PlanResult(stamp=stamp, trajectory=np.zeros((5, 2)) if ok else None, chains=[],
                      failure=None if ok else 'parse_failure: none', timings_ms={},
                      backend='kinematic', model='m', method='cot', samples=1, prompt_hash='')
    return GuardedPlan(plan=plan, mode=GuardMode.REPORT)


class Node:
    """The parts settle() updates, as the node holds them."""

    def __init__(self) -> None:
        self.timeline = TimelineGuard(tolerance_s=1.0)
        self.stats = NodeStats()
        self.tally = GuardTally()

    def settle(self, stamp: float, epoch: int = 0, ok: bool = True, in_order: bool = True
               ) -> Outcome:
        return settle(Frame(None, stamp, 0.0, epoch), guarded(stamp, ok), 12.0,
                      timeline=self.timeline, stats=self.stats, tally=self.tally,
                      in_order=in_order)


def test_plans_in_order_are_published_and_an_older_one_is_stale() -> None:
    node = Node()
    assert node.settle(5.0) is Outcome.PUBLISHED
    assert node.settle(4.0) is Outcome.STALE
    assert node.settle(5.0) is Outcome.STALE        # the same stamp again
    assert node.settle(6.0) is Outcome.PUBLISHED
    values = node.stats.snapshot().values()
    assert values['frames_planned'] == 2 and values['frames_stale'] == 2
    assert values['last_latency_ms'] == '12.0'
    assert node.tally.counts['frames_guarded'] == 2


def test_a_failed_plan_is_published_but_does_not_make_older_ones_stale() -> None:
    node = Node()
    assert node.settle(5.0, ok=False) is Outcome.PUBLISHED
    assert node.settle(4.0) is Outcome.PUBLISHED
    assert node.stats.snapshot().values()['frames_failed'] == 1


def test_with_frames_in_flight_nothing_is_stale() -> None:
    node = Node()
    assert node.settle(5.0, in_order=False) is Outcome.PUBLISHED
    assert node.settle(4.0, in_order=False) is Outcome.PUBLISHED
    assert node.stats.snapshot().values()['frames_planned'] == 2


def test_a_plan_of_a_restarted_timeline_is_discarded_uncounted_as_planned() -> None:
    node = Node()
    node.timeline.observe(Source.IMAGE, 100.0, 0.0)
    node.timeline.observe(Source.IMAGE, 1.0, 0.0)   # time restarted: epoch 1
    assert node.settle(100.0, epoch=0) is Outcome.DISCARDED
    values = node.stats.snapshot().values()
    assert values['discarded_after_time_jump'] == 1 and values['frames_planned'] == 0
    assert not node.tally.counts
    assert node.settle(1.0, epoch=1) is Outcome.PUBLISHED


def test_a_published_plan_logs_its_failure_and_the_guards_stop() -> None:
    assert plan_problems(guarded(5.0)) == (None, None)
    assert plan_problems(guarded(5.0, ok=False)) == ('frame 5.000: parse_failure: none', None)
    stopped = GuardedPlan(plan=guarded(6.0).plan, mode=GuardMode.STOP, action='stop')
    assert stopped.stopped
    assert plan_problems(stopped) == (
        None, 'frame 6.000: stop plan published (plan guard): every chain was unsafe')
