"""use_sim_time and a replay restart: /clock jumps back, the planner forgets the old run."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import String

from offemma_msgs_py import decode_reasoning, path_to_trajectory, sec_to_sec_nanosec
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS

from .conftest import (
    GraphProcess,
    RosProbe,
    diag_status,
    diag_values,
    header_stamp,
    make_image,
    odometry_track,
    plan_until_answered,
    record_stamp,
    serve_graph,
    stamp_of,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture(scope='module')
def graph() -> Iterator[GraphProcess]:
    yield from serve_graph(['--no-segment', '--use-sim-time', '--backend', 'kinematic',
                            '--set', 'planner_node:visual_prompt=raw',
                            '--set', 'planner_node:path_frame=base',
                            '--set', 'planner_node:input_qos=reliable',
                            '--set', 'planner_node:samples=2',
                            '--set', 'planner_node:history.wait_s=1.5',
                            '--set', 'planner_node:diagnostics.period_s=0.2'])


def _clock(seconds: float) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec_to_sec_nanosec(seconds)
    return msg


def test_clock_jump_back_resets_history_and_pairing(graph: GraphProcess,
                                                    probe: RosProbe) -> None:
    clock = probe.publisher(Clock, '/clock', 10)
    camera = probe.publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
    odom = probe.publisher(Odometry, '/odometry/filtered', ODOMETRY_QOS)
    paths = probe.collect(Path, 'offemma/planner/path', PLAN_QOS)
    records = probe.collect(String, 'offemma/planner/reasoning', PLAN_QOS)
    diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 10)
    probe.wait_matched(clock, camera, odom, paths, records, diagnostics)
    # The graph answers at all (its writers matched ours), on a clock that only moves on.
    plan_until_answered(camera, odom, 50.0, (records, record_stamp), (paths, header_stamp),
                        clock=clock)

    def record_for(stamp: float) -> dict:
        msg = records.wait_for(lambda m: decode_reasoning(m.data)['stamp'] == stamp,
                               what=f'record at {stamp}')
        return decode_reasoning(msg.data)

    def planner_values(predicate) -> dict[str, str]:
        array = diagnostics.wait_for(
            lambda a: (s := diag_status(a, 'planner_node: planner')) is not None
            and predicate(diag_values(s), a), what='planner diagnostics')
        return diag_values(diag_status(array, 'planner_node: planner'))

    # First run of the "bag": sim time 100, 2 m/s.
    clock.publish(_clock(100.0))
    for msg in odometry_track(94.0, 100.5, speed=2.0, yaw_rate=0.0):
        odom.publish(msg)
    first = make_image(100.0)
    camera.publish(first)
    assert record_for(100.0)['failure'] is None
    path = paths.wait_for(lambda m: stamp_of(m) == stamp_of(first), what='first path')
    assert path_to_trajectory(path)[-1] == pytest.approx([10.0, 0.0], abs=0.05)
    # Diagnostics are stamped in sim time: the node follows /clock.
    values = planner_values(lambda v, a: a.header.stamp.sec >= 100)
    assert values['time_jumps'] == '0'

    # The bag restarts: /clock goes back to 5 s, then odometry (now 6 m/s) and a frame.
    clock.publish(_clock(5.0))
    planner_values(lambda v, a: v['time_jumps'] == '1')
    # Stragglers of the first run, delivered after the jump: dropped, not a second jump.
    odom.publish(odometry_track(101.0, 101.0, speed=2.0, yaw_rate=0.0)[0])
    camera.publish(make_image(101.0))
    planner_values(lambda v, a: int(v['stragglers_dropped']) >= 2)
    for msg in odometry_track(0.0, 5.5, speed=6.0, yaw_rate=0.0):
        odom.publish(msg)
    second = make_image(5.0)
    camera.publish(second)
    record = record_for(5.0)
    assert record['failure'] is None, record['failure']
    # Planned from the new odometry only: every history sample is the new run's 6 m/s,
    # and the history is complete (the old run's states would not even be accepted).
    assert record['history']['speeds'] == pytest.approx([6.0] * 5)
    assert record['history']['complete'] is True
    path = paths.wait_for(lambda m: stamp_of(m) == stamp_of(second), what='second path')
    assert path_to_trajectory(path)[-1] == pytest.approx([30.0, 0.0], abs=0.05)
    # One reset for one restart: the new odometry did not trigger another (a status
    # published after the second plan, which is done: its Path has come).
    diagnostics.clear()
    values = planner_values(lambda v, a: True)
    assert values['time_jumps'] == '1'
    assert int(values['frames_planned']) >= 2
    assert not [m for m in records.messages if decode_reasoning(m.data)['stamp'] == 101.0]
