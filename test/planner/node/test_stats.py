"""NodeStats: what each event counts, and the snapshot the node publishes as diagnostics."""

from __future__ import annotations

import numpy as np

from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_planner.backends import make_backend
from offemma_planner.node.stats import NodeStats, input_status
from offemma_planner.planning.planner import ChainResult, Planner, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig


def result(ok: bool, chain_failures: list[str | None], failure: str | None = None
           ) -> PlanResult:
    chains = [ChainResult(index=i, text='', actions=None, trajectory=None, failure=f)
              for i, f in enumerate(chain_failures)]
    return PlanResult(stamp=1.0, trajectory=np.zeros((5, 2)) if ok else None, chains=chains,
                      failure=failure, timings_ms={}, backend='kinematic', model='m',
                      method='cot-sc', samples=len(chains), prompt_hash='')


def test_snapshot_counts_frames_and_keeps_the_last_failure() -> None:
    stats = NodeStats()
    assert stats.snapshot().values()['frames_planned'] == 0
    assert not stats.snapshot().last_frame_failed
    stats.count('frames_received')
    stats.count('frames_received')
    stats.planned(result(True, [None, 'parse_failure: x']), latency_ms=12.34)
    stats.skipped('superseded')
    stats.planned(result(False, ['a', 'b'], failure='backend_error: down'), latency_ms=5.0)
    snap = stats.snapshot()
    values = snap.values()
    assert values['frames_received'] == 2
    assert values['frames_planned'] == 1 and values['frames_failed'] == 1
    assert values['backend_errors'] == 1
    assert values['frames_skipped'] == 1 and values['skipped_superseded'] == 1
    assert values['parse_failure_rate'] == '0.750'
    assert values['last_latency_ms'] == '5.0'
    assert values['last_failure'] == 'backend_error: down'
    assert snap.last_frame_failed


def test_a_planned_frame_clears_the_failed_state_and_snapshots_do_not_alias() -> None:
    stats = NodeStats()
    stats.failed('bad_image: empty')
    before = stats.snapshot()
    assert before.last_frame_failed and before.counts['failed'] == 1
    assert before.values()['backend_errors'] == 0
    stats.planned(result(True, [None]), latency_ms=1.0)
    after = stats.snapshot()
    assert not after.last_frame_failed and after.values()['last_failure'] == ''
    assert before.counts['failed'] == 1 and 'planned' not in before.counts


def test_input_status_levels_follow_the_age() -> None:
    ages = (1.0, 3.0)
    never = input_status('n', 't', None, None, ages)   # awaited, not lost
    assert never['level'] == WARN and never['message'] == 'no message received yet'
    assert input_status('n', 't', 0.5, 2.0, ages)['level'] == OK
    warn = input_status('n', 't', 2.0, 2.0, ages)
    assert warn['level'] == WARN and warn['values']['newest_stamp'] == '2.000'
    lost = input_status('n', 't', 4.0, None, ages)
    assert lost['level'] == ERROR and lost['message'] == 'lost: no message for 4.0 s'
    assert input_status('n', 't', 4.0, None, (1.0, 0.0))['level'] == WARN   # timeout 0: off


def test_planner_status_warns_while_the_last_frame_failed() -> None:
    planner = Planner(PlannerConfig(samples=3), make_backend(PlannerConfig()))
    stats = NodeStats()
    idle = stats.snapshot().planner_status('n: planner', planner, 0.0)
    assert idle['level'] == OK and idle['message'] == 'idle'
    assert idle['values']['samples'] == 3 and idle['values']['backend'] == 'kinematic'
    stats.failed('bad_image: empty')
    failed = stats.snapshot().planner_status('n: planner', planner, 1.25)
    assert failed['level'] == WARN and failed['message'] == 'last frame failed: bad_image: empty'
    assert failed['values']['planning_for_s'] == '1.2'
