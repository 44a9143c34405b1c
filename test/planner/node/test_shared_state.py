"""SharedState: a frame goes in, is taken with its history and planner once odometry covers
it, and settles into a counted outcome with its record; frames that are skipped, fail or
raise get counted records; a parameter change swaps the planner; the statuses come in the
published order."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest

from offemma_msgs_py import decode_reasoning, encode_reasoning
from offemma_msgs_py.diagnostics import OK
from offemma_msgs_py.ego import EgoState
from offemma_planner.backends import make_backend
from offemma_planner.core.history import EgoHistory
from offemma_planner.node.diagnostics import InputTopics
from offemma_planner.node.plan_outcome import Outcome
from offemma_planner.node.planned_record import STALE_FAILURE
from offemma_planner.node.planner_switch import StagedPlanner
from offemma_planner.node.shared_state import SharedState, Work
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig

CONFIG = PlannerConfig(guard_mode='off', visual_prompt='none', base_frame='rig')
TOPICS = InputTopics(odometry='/odom', image='/camera', labels='/labels')


def state(in_flight: int = 1) -> tuple[SharedState, list[str]]:
    jumps: list[str] = []
    return SharedState(CONFIG, in_flight=in_flight, time_jump_tolerance_s=1.0,
                       on_time_jump=jumps.append), jumps


def drive(shared: SharedState, until: float) -> None:
    """Odometry at 10 Hz from 0 to `until` s, 2 m/s straight ahead."""
    for tick in range(int(until * 10) + 1):
        stamp = tick / 10
        shared.on_odometry(EgoState(stamp=stamp, x=2.0 * stamp, y=0.0, yaw=0.0, speed=2.0,
                                    yaw_rate=0.0))


def planned(shared: SharedState, work: Work) -> tuple[Outcome, dict]:
    """What the node's worker does with a taken frame, without ROS."""
    assert isinstance(work.history, EgoHistory)
    result = work.planner.plan(images=[], history=work.history, stamp=work.frame.stamp)
    guarded = shared.guard_plan(work.frame.stamp, result, work.planner.config, 0.0)
    return shared.settle(work.frame, guarded, work.history, work.planner.config, 25.0)


def values(shared: SharedState) -> dict:
    return shared.statuses('n', TOPICS, (1.0, 3.0))[0]['values']


def test_a_frame_is_taken_once_odometry_covers_it_and_settles_with_its_record() -> None:
    shared, jumps = state()
    assert shared.on_image('frame', 5.0) is None
    drive(shared, 5.0)
    work = shared.take(0)
    assert work is not None and work.frame.msg == 'frame' and work.retired == []
    assert work.planner is shared.planner
    assert values(shared)['frames_in_flight'] == 1
    outcome, record = planned(shared, work)
    shared.release(0)
    assert outcome is Outcome.PUBLISHED
    assert record['stamp'] == 5.0 and record['trajectory'] is not None
    assert record['node']['latency_ms'] == 25.0 and record['node']['visual_prompt'] == 'none'
    assert record['history']['speeds'][-1] == pytest.approx(2.0)
    decode_reasoning(encode_reasoning(record))
    # the same stamp again: its plan is stale, the record kept without a trajectory
    shared.on_image('again', 5.0)
    again = shared.take(0)
    assert again is not None
    outcome, record = planned(shared, again)
    assert outcome is Outcome.STALE
    assert record['trajectory'] is None and record['failure'] == STALE_FAILURE
    shared.release(0)
    counted = values(shared)
    assert counted['frames_planned'] == 1 and counted['frames_stale'] == 1
    assert counted['frames_received'] == 2 and counted['frames_in_flight'] == 0
    assert jumps == []


def test_a_frame_without_odometry_is_taken_after_the_wait_with_the_reason() -> None:
    shared, _ = state()
    shared.on_image('frame', 5.0)
    work = shared.take(0)   # history.wait_s (0.5 s) passes with no odometry
    assert work is not None and work.history[0] == 'no_odometry'
    record = shared.skipped(work.frame, *work.history, planner=work.planner)
    assert record is not None and record['failure'].startswith('skipped_no_odometry: ')
    assert record['trajectory'] is None and record['frame_id'] == 'rig'
    assert values(shared)['frames_skipped'] == 1


def test_a_superseded_frame_of_a_restarted_timeline_is_neither_counted_nor_recorded() -> None:
    shared, jumps = state()
    shared.on_image('old', 50.0)
    superseded = shared.on_image('new', 50.5)
    assert superseded is not None and superseded.msg == 'old'
    record = shared.skipped(superseded, 'superseded', 'a newer frame')
    assert record is not None and record['failure'] == 'skipped_superseded: a newer frame'
    shared.on_clock(60.0)
    shared.on_clock(10.0)   # /clock went back: a new timeline
    assert len(jumps) == 1
    assert shared.skipped(superseded, 'superseded', 'a newer frame') is None
    assert values(shared)['frames_skipped'] == 2   # the one above, and 'new' at the jump


def test_failed_and_raised_frames_are_counted_and_say_why() -> None:
    shared, _ = state()
    shared.on_image('frame', 5.0)
    drive(shared, 5.0)
    work = shared.take(0)
    assert work is not None
    failed = shared.failed(work.frame, work.planner, 'bad_image: empty')
    raised = shared.raised(work.frame, work.planner, RuntimeError('boom'))
    shared.count('images_undecodable')
    assert failed['failure'] == 'bad_image: empty' and failed['trajectory'] is None
    assert raised['failure'] == 'exception: RuntimeError: boom'
    counted = values(shared)
    assert counted['frames_failed'] == 1 and counted['plan_exceptions'] == 1
    assert counted['images_undecodable'] == 1


def test_a_change_sets_the_tolerance_and_swaps_the_planner() -> None:
    shared, _ = state()
    old = shared.planner
    shared.change(None, 2.5)
    assert shared.timeline.tolerance_s == 2.5 and shared.planner is old
    config = PlannerConfig(guard_mode='off', visual_prompt='none', samples=3)
    new = Planner(config, old.backend)
    shared.change(StagedPlanner(new, new_backend=False, changed=frozenset({'samples'})), 1.0)
    assert shared.planner is new and shared.timeline.tolerance_s == 1.0
    assert shared.to_close() == [new]   # shares the old one's backend: nothing retired


def test_a_new_backend_retires_the_old_planner_to_the_next_worker() -> None:
    shared, _ = state()
    old = shared.planner
    new = Planner(CONFIG, make_backend(CONFIG))
    shared.change(StagedPlanner(new, new_backend=True, changed=frozenset({'model'})), 1.0)
    shared.on_image('frame', 5.0)
    drive(shared, 5.0)
    work = shared.take(0)
    assert work is not None and work.planner is new and work.retired == [old]


def test_labels_and_camera_info_are_kept_for_the_guard() -> None:
    shared, _ = state()
    labels = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=4, nanosec=0)))
    shared.on_labels(labels)
    shared.on_camera_info('info')
    assert shared.guard.labels.get(4.0) is labels and shared.guard.camera_info == 'info'


def test_statuses_in_order_naming_the_topics() -> None:
    shared, _ = state(in_flight=3)
    statuses = shared.statuses('n', TOPICS, (1.0, 3.0))
    assert [s['name'] for s in statuses] == ['n: planner', 'n: odometry input',
                                             'n: image input', 'n: plan guard', 'n: input QoS']
    assert [s['hardware_id'] for s in statuses[1:4]] == ['/odom', '/camera', 'guard']
    assert statuses[4]['level'] == OK and statuses[4]['values']['incompatible_qos_events'] == 0
    assert statuses[3]['values']['labels_topic'] == '/labels'
    assert statuses[0]['values']['max_in_flight'] == 3


def test_stop_ends_a_worker_waiting_for_a_frame() -> None:
    shared, _ = state()
    taken: list[Work | None] = []
    worker = threading.Thread(target=lambda: taken.append(shared.take(0)))
    worker.start()
    shared.stop()
    worker.join(timeout=5.0)
    assert not worker.is_alive() and taken == [None]
