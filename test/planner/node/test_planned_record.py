"""planned_record: the reasoning record of a planned, stale or unplanned frame carries the
guarded plan, the history, the node's timings, and passes the reasoning schema."""

from __future__ import annotations

import pytest

from offemma_msgs_py import decode_reasoning, encode_reasoning
from offemma_msgs_py.legend import load_legend
from offemma_planner.backends import make_backend
from offemma_planner.core.history import EgoHistory
from offemma_planner.guard.plan_guard import GuardMode, PlanGuard, load_guard_config
from offemma_planner.node.planned_record import (
    STALE_FAILURE,
    mark_stale,
    not_planned_record,
    planned_record,
)
from offemma_planner.planning.guarded_plan import GuardedPlan, guard_plan
from offemma_planner.planning.planner import Planner, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig

HISTORY = EgoHistory(times=(-2.0, -1.0, 0.0), speeds=(1.5, 2.0, 2.5),
                     curvatures=(0.0, 0.01, 0.02), complete=False)


def unguarded(result: PlanResult, planner: Planner) -> GuardedPlan:
    """The plan after guard.mode off, as the node makes it."""
    guard = PlanGuard(load_guard_config(), load_legend())
    return guard_plan(result, guard, GuardMode.OFF, labels=None, camera=None,
                      config=planner.config)


@pytest.fixture(scope='module')
def planner() -> Planner:
    config = PlannerConfig(base_frame='rig', visual_prompt='mask', samples=2, guard_mode='off')
    return Planner(config, make_backend(config))


def test_a_planned_frame_has_the_plan_guard_history_and_timings(planner: Planner) -> None:
    result = planner.plan(images=[], history=HISTORY, stamp=12.5)
    assert result.ok
    guarded = unguarded(result, planner)
    record = planned_record(guarded, HISTORY, planner.config, latency_ms=40.0, waited_ms=55.0)
    assert record['stamp'] == 12.5 and record['frame_id'] == 'rig'
    assert record['trajectory'] == result.to_record('rig')['trajectory'] is not None
    assert record['guard'] == guarded.to_record() and record['guard']['mode'] == 'off'
    assert record['history'] == {'times': [-2.0, -1.0, 0.0], 'speeds': [1.5, 2.0, 2.5],
                                 'curvatures': [0.0, 0.01, 0.02], 'complete': False}
    assert record['node'] == {'latency_ms': 40.0, 'wait_ms': 15.0, 'visual_prompt': 'mask'}
    decoded = decode_reasoning(encode_reasoning(record))
    assert decoded['history'] == record['history'] and decoded['node'] == record['node']


def test_the_record_is_the_guarded_plans_not_the_models(planner: Planner) -> None:
    model = planner.plan(images=[], history=HISTORY, stamp=3.0)
    stop = planner.plan(images=[], history=EgoHistory((0.0,), (0.0,), (0.0,), True), stamp=3.0)
    guarded = GuardedPlan(plan=stop, mode=GuardMode.STOP, action='stop')
    record = planned_record(guarded, HISTORY, planner.config, latency_ms=1.0, waited_ms=1.0)
    assert record['trajectory'] == stop.to_record('rig')['trajectory']
    assert record['trajectory'] != model.to_record('rig')['trajectory']
    assert record['guard']['action'] == 'stop'


def test_a_stale_plan_keeps_its_chains_but_no_trajectory(planner: Planner) -> None:
    result = planner.plan(images=[], history=HISTORY, stamp=4.0)
    guarded = unguarded(result, planner)
    record = mark_stale(planned_record(guarded, HISTORY, planner.config, latency_ms=1.0,
                                       waited_ms=2.0))
    assert record['trajectory'] is None and record['failure'] == STALE_FAILURE
    assert len(record['chains']) == 2 and record['history']['complete'] is False
    decode_reasoning(encode_reasoning(record))


def test_an_unplanned_frame_has_the_same_layout_without_a_plan(planner: Planner) -> None:
    record = not_planned_record(planner, 7.0, 'skipped_no_odometry: none yet')
    assert record['trajectory'] is None and record['chains'] == []
    assert record['failure'] == 'skipped_no_odometry: none yet'
    assert record['frame_id'] == 'rig' and record['samples'] == 2
    assert record['node'] == {'visual_prompt': 'mask'}
    assert 'guard' not in record and 'history' not in record
    decoded = decode_reasoning(encode_reasoning(record))
    assert decoded['stamp'] == 7.0 and decoded['failure'] == record['failure']
