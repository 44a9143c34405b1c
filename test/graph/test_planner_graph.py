"""planner_node over real DDS, started by offemma-graph: plans, records, parameters, faults.

One graph for the module (--no-segment, visual_prompt raw, kinematic backend, a namespace),
this process publishing camera and odometry as the vehicle would.
"""

from __future__ import annotations

import contextlib
import math
import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.parameter import Parameter as RclpyParameter
from sensor_msgs.msg import Image
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from offemma_msgs_py import decode_reasoning, path_to_trajectory
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS

from .conftest import (
    WAIT_S,
    GraphProcess,
    RosProbe,
    diag_status,
    diag_values,
    header_stamp,
    level_of,
    make_image,
    odometry_track,
    plan_until_answered,
    planned_record_stamp,
    serve_graph,
    stamp_of,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = '/offemma_test'
SAMPLES = 3
HISTORY_WAIT_S = 1.5
CAMERA = '/test_camera/image_raw'
ODOM = '/test/odom'
PLANNER_STATUS = 'planner_node: planner'


@pytest.fixture(scope='module')
def graph() -> Iterator[GraphProcess]:
    yield from serve_graph([
        '--no-segment', '--namespace', NS.strip('/'), '--backend', 'kinematic',
        '--set', 'planner_node:visual_prompt=raw',
        '--set', f'planner_node:samples={SAMPLES}',
        # generous: under load odometry sent just before a frame may be processed after it
        '--set', f'planner_node:history.wait_s={HISTORY_WAIT_S}',
        '--set', 'planner_node:diagnostics.period_s=0.25',
        '--set', 'planner_node:diagnostics.warn_age_s=0.6',
        '--set', 'planner_node:input_timeout_s=1.5',
        # the plan as planned, every large frame (test_vehicle_stack: the defaults)
        '--set', 'planner_node:path_frame=base', '--set', 'planner_node:input_qos=reliable',
        '--remap', f'/pylon_camera_node/image_raw:={CAMERA}',
        '--remap', f'/odometry/filtered:={ODOM}',
    ])


def chains_stamp(msg: MarkerArray) -> float | None:
    return header_stamp(msg.markers[-1]) if msg.markers else None


class Io:
    """The probe's publishers and collectors for this graph."""

    def __init__(self, probe: RosProbe) -> None:
        self.probe = probe
        self.camera = probe.publisher(Image, CAMERA, IMAGE_QOS)
        self.odom = probe.publisher(Odometry, ODOM, ODOMETRY_QOS)
        self.paths = probe.collect(Path, f'{NS}/offemma/planner/path', PLAN_QOS)
        self.chains = probe.collect(MarkerArray, f'{NS}/offemma/planner/chains', PLAN_QOS)
        self.records = probe.collect(String, f'{NS}/offemma/planner/reasoning', PLAN_QOS)
        self.diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 10)
        probe.wait_matched(self.camera, self.odom, self.paths, self.chains, self.records,
                           self.diagnostics)
        # One planned frame before the tests: every output's writer has matched our reader.
        plan_until_answered(self.camera, self.odom, 50.0, (self.records, planned_record_stamp),
                            (self.paths, header_stamp), (self.chains, chains_stamp))
        for collector in (self.paths, self.chains, self.records, self.diagnostics):
            collector.clear()

    def drive(self, start: float, end: float, speed: float = 2.0,
              yaw_rate: float = 0.2) -> None:
        for msg in odometry_track(start, end, speed, yaw_rate):
            self.odom.publish(msg)

    def record_for(self, stamp: float, timeout: float = 20.0) -> dict:
        msg = self.records.wait_for(
            lambda m: abs(decode_reasoning(m.data)['stamp'] - stamp) < 1e-6, timeout,
            f'reasoning record for stamp {stamp}')
        return decode_reasoning(msg.data)

    def planner_status(self, predicate: Callable[[dict[str, str]], bool], what: str,
                       timeout: float = WAIT_S) -> Any:
        """The planner's status in the first /diagnostics whose values pass predicate."""
        array = self.diagnostics.wait_for(
            lambda a: (s := diag_status(a, PLANNER_STATUS)) is not None
            and predicate(diag_values(s)), timeout, what)
        return diag_status(array, PLANNER_STATUS)

    def call(self, srv_type, name: str, request):
        return self.probe.call(srv_type, name, request)

    def set_param(self, name: str, value: bool | int | float | str):
        request = SetParameters.Request(
            parameters=[RclpyParameter(name, value=value).to_parameter_msg()])
        return self.call(SetParameters, f'{NS}/planner_node/set_parameters', request).results[0]

    @contextlib.contextmanager
    def silent_openai_backend(self, timeout_s: float, *, listening: bool) -> Iterator[None]:
        """planner_node on the openai backend at a local port that never answers (a server
        that accepts and stays silent when listening, else a port nobody listens on), then
        back on the kinematic backend."""
        server = socket.socket()
        try:
            if listening:
                server.bind(('127.0.0.1', 0))
                server.listen(8)    # accepts connections (kernel backlog) and never answers
                port = server.getsockname()[1]
            else:
                port = _free_port()   # nothing listens there
            for name, value in (('openai.base_url', f'http://127.0.0.1:{port}/v1'),
                                ('openai.retries', 0), ('openai.timeout_s', timeout_s),
                                ('backend', 'openai')):
                assert self.set_param(name, value).successful
            yield
        finally:
            server.close()
            assert self.set_param('backend', 'kinematic').successful


@pytest.fixture(scope='module')
def io(graph: GraphProcess, probe: RosProbe) -> Io:
    return Io(probe)


def _expected_end(speed: float, curvature: float, horizon_s: float) -> tuple[float, float]:
    arc = speed * horizon_s
    return math.sin(arc * curvature) / curvature, (1 - math.cos(arc * curvature)) / curvature


def test_frame_is_planned_path_chains_and_record(io: Io) -> None:
    io.drive(94.0, 100.0, speed=2.0, yaw_rate=0.2)
    stamp = 100.0 + 0.123456789
    io.drive(100.0, 100.5, speed=2.0, yaw_rate=0.2)
    image = make_image(stamp)
    io.camera.publish(image)

    record = io.record_for(stamp)
    assert record['failure'] is None, record['failure']
    assert record['backend'] == 'kinematic'
    assert record['samples'] == SAMPLES and len(record['chains']) == SAMPLES
    assert record['frame_id'] == 'base_link'
    assert record['history']['complete'] is True
    assert record['history']['speeds'][-1] == pytest.approx(2.0)

    path = io.paths.wait_for(lambda m: stamp_of(m) == stamp_of(image), what='path')
    assert path.header.frame_id == 'base_link'
    xy = path_to_trajectory(path)
    assert xy.shape == (5, 2)
    # Constant 2 m/s on a 0.1 1/m arc for 5 s (exact-arc kinematics).
    end = _expected_end(2.0, 0.1, 5.0)
    assert xy[-1] == pytest.approx(end, abs=0.05)
    assert record['trajectory'][-1] == pytest.approx(list(end), abs=0.05)

    markers = io.chains.wait_for(
        lambda m: m.markers and stamp_of(m.markers[-1]) == stamp_of(image), what='chains')
    assert markers.markers[0].action == Marker.DELETEALL
    strips = [m for m in markers.markers if m.action == Marker.ADD]
    assert len(strips) == SAMPLES
    assert all(m.type == Marker.LINE_STRIP and m.ns == 'chains' for m in strips)
    assert len(strips[0].points) == 6  # origin + 5 steps


def test_full_resolution_frame_arrives_and_is_planned(io: Io) -> None:
    io.drive(100.5, 110.0, speed=3.0, yaw_rate=0.0)
    stamp = 110.0
    image = make_image(stamp, width=1920, height=1200)
    io.camera.publish(image)
    record = io.record_for(stamp)
    assert record['failure'] is None, record['failure']
    path = io.paths.wait_for(lambda m: stamp_of(m) == stamp_of(image), what='path')
    assert path_to_trajectory(path)[-1] == pytest.approx([15.0, 0.0], abs=0.05)


def test_frame_ahead_of_odometry_is_skipped_with_a_reason(io: Io) -> None:
    stamp = 200.0   # odometry ends at 110
    io.camera.publish(make_image(stamp))
    record = io.record_for(stamp)
    assert record['trajectory'] is None
    assert record['failure'].startswith('skipped_odometry_behind')
    assert not any(stamp_of(m) == (200, 0) for m in io.paths.messages)


def test_undecodable_image_is_a_counted_failure(io: Io) -> None:
    io.drive(200.0, 221.0, speed=1.0, yaw_rate=0.0)
    stamp = 220.5
    bad = make_image(stamp)
    bad.encoding = 'yuv422_yuy2'
    io.camera.publish(bad)
    record = io.record_for(stamp)
    assert record['trajectory'] is None
    assert record['failure'].startswith('bad_image')
    status = io.planner_status(lambda v: int(v['frames_failed']) >= 1,
                               'failure counted in diagnostics')
    assert diag_values(status)['backend'] == 'kinematic'


def test_parameters_through_the_standard_services(io: Io) -> None:
    listed = io.call(ListParameters, f'{NS}/planner_node/list_parameters',
                     ListParameters.Request()).result.names
    for name in ('samples', 'method', 'history.wait_s', 'image_topic', 'backend',
                 'input_timeout_s', 'path_frame', 'use_sim_time'):
        assert name in listed

    got = io.call(GetParameters, f'{NS}/planner_node/get_parameters',
                  GetParameters.Request(names=['samples', 'visual_prompt', 'history.wait_s']))
    assert got.values[0].integer_value == SAMPLES
    assert got.values[1].string_value == 'raw'
    assert got.values[2].double_value == pytest.approx(HISTORY_WAIT_S)

    described = io.call(DescribeParameters, f'{NS}/planner_node/describe_parameters',
                        DescribeParameters.Request(names=['samples', 'generation.top_p',
                                                          'image_topic'])).descriptors
    assert described[0].description and described[0].integer_range[0].to_value == 64
    assert described[1].floating_point_range[0].to_value == pytest.approx(1.0)
    assert described[2].read_only

    refused = io.set_param('samples', 1000)          # outside the descriptor's range
    assert not refused.successful and refused.reason
    refused = io.set_param('method', 'telepathy')    # the planner's own check
    assert not refused.successful and 'method' in refused.reason
    refused = io.set_param('image_topic', '/other')  # read-only
    assert not refused.successful

    accepted = io.set_param('samples', 4)
    assert accepted.successful, accepted.reason
    io.drive(221.0, 231.0, speed=1.0, yaw_rate=0.0)
    stamp = 230.0
    io.camera.publish(make_image(stamp))
    assert len(io.record_for(stamp)['chains']) == 4
    assert io.set_param('samples', SAMPLES).successful


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return int(sock.getsockname()[1])


def test_backend_that_cannot_answer_is_counted_and_the_node_lives(io: Io) -> None:
    with io.silent_openai_backend(1.0, listening=False):
        io.drive(231.0, 241.0, speed=1.0, yaw_rate=0.0)
        for stamp in (240.0, 240.5):
            io.camera.publish(make_image(stamp))
            record = io.record_for(stamp)
            assert record['trajectory'] is None
            assert record['backend'] == 'openai'
            assert record['failure'].startswith('backend_error'), record['failure']
            time.sleep(0.05)
        status = io.planner_status(lambda v: int(v['backend_errors']) >= 2,
                                   'backend errors counted')
        assert level_of(status) == 1   # WARN
    io.drive(241.0, 246.0, speed=1.0, yaw_rate=0.0)
    io.camera.publish(make_image(245.0))
    assert io.record_for(245.0)['failure'] is None


def test_odometry_silence_goes_warn_then_error_and_recovers(io: Io) -> None:
    io.drive(246.0, 247.0)
    ok_since = time.monotonic()

    def odom_level(level: int):
        def check(array: DiagnosticArray) -> bool:
            status = diag_status(array, 'planner_node: odometry input')
            return status is not None and level_of(status) == level and \
                array.header.stamp.sec + array.header.stamp.nanosec * 1e-9 > 0
        return check

    io.diagnostics.clear()
    io.diagnostics.wait_for(odom_level(1), timeout=10, what='odometry WARN')
    io.diagnostics.wait_for(odom_level(2), timeout=10, what='odometry ERROR (lost)')
    assert time.monotonic() - ok_since >= 1.0
    io.drive(247.0, 248.0)
    io.diagnostics.clear()
    io.diagnostics.wait_for(odom_level(0), timeout=10, what='odometry OK again')
    # still planning after the silence
    io.drive(248.0, 251.0, speed=1.0, yaw_rate=0.0)
    io.camera.publish(make_image(250.0))
    assert io.record_for(250.0)['failure'] is None


def test_waiting_frame_is_superseded_by_a_newer_one(io: Io) -> None:
    """Live mode: only the newest frame is planned; the one it replaced gets a record."""
    io.drive(251.0, 260.0, speed=1.0, yaw_rate=0.0)
    # Both frames are ahead of odometry, so the first one is still waiting (history.wait_s)
    # when the second arrives.
    io.camera.publish(make_image(260.5))
    time.sleep(0.05)
    io.camera.publish(make_image(260.6))
    io.drive(260.0, 261.0, speed=1.0, yaw_rate=0.0)
    first = io.record_for(260.5)
    assert first['trajectory'] is None
    assert first['failure'].startswith('skipped_superseded')
    second = io.record_for(260.6)
    assert second['failure'] is None, second['failure']


def test_a_frame_not_newer_than_the_last_plan_is_not_published(io: Io) -> None:
    io.drive(261.0, 266.0, speed=1.0, yaw_rate=0.0)
    image = make_image(265.0)
    io.camera.publish(image)
    assert io.record_for(265.0)['failure'] is None
    io.records.clear()
    io.paths.clear()
    io.chains.clear()
    io.camera.publish(image)      # the same stamp again
    record = io.record_for(265.0)
    assert record['trajectory'] is None and record['failure'].startswith('stale')
    time.sleep(0.3)
    assert not io.paths.messages and not io.chains.messages
    assert io.planner_status(lambda v: int(v['frames_stale']) >= 1,
                             'stale frame counted') is not None


def test_services_and_diagnostics_answer_during_a_slow_plan(io: Io) -> None:
    """The VLM call runs on the worker: a 3 s plan does not block the executor."""
    with io.silent_openai_backend(3.0, listening=True):
        io.drive(266.0, 271.0, speed=1.0, yaw_rate=0.0)
        io.diagnostics.clear()
        started = time.monotonic()
        io.camera.publish(make_image(270.0))
        io.planner_status(lambda v: float(v['planning_for_s']) > 0.5,
                          'diagnostics while planning', timeout=10)
        t0 = time.monotonic()
        got = io.call(GetParameters, f'{NS}/planner_node/get_parameters',
                      GetParameters.Request(names=['samples']))
        answered_in = time.monotonic() - t0
        assert got.values[0].integer_value == SAMPLES
        record = io.record_for(270.0, timeout=20)
        elapsed = time.monotonic() - started
        assert record['failure'].startswith('backend_error'), record['failure']
        assert elapsed >= 2.5, 'the plan was expected to wait for the 3 s timeout'
        assert answered_in < 1.0, f'get_parameters took {answered_in:.2f} s during the plan'


def test_record_then_replay_with_the_recorded_backend(io: Io, tmp_path) -> None:
    """Replies recorded from one run answer the replayed run; a frame the file lacks is a
    counted backend failure, and the node goes on."""
    replies = tmp_path / 'replies.jsonl'
    assert io.set_param('record.path', str(replies)).successful
    io.drive(275.0, 281.0, speed=1.5, yaw_rate=0.1)
    io.camera.publish(make_image(280.0))
    planned = io.record_for(280.0)
    assert planned['failure'] is None, planned['failure']
    assert io.set_param('record.path', '').successful
    assert io.set_param('recorded.path', str(replies)).successful
    assert io.set_param('backend', 'recorded').successful
    try:
        io.records.clear()
        # The "bag" restarts: odometry goes back 6 s (a time jump), then the same drive.
        io.drive(275.0, 283.0, speed=1.5, yaw_rate=0.1)
        io.camera.publish(make_image(280.0))
        replayed = io.record_for(280.0)
        assert replayed['backend'] == 'recorded'
        assert replayed['failure'] is None, replayed['failure']
        assert np.allclose(replayed['trajectory'], planned['trajectory'])
        assert replayed['prompt_hash'] == planned['prompt_hash']
        io.camera.publish(make_image(282.0))
        missing = io.record_for(282.0)
        assert missing['trajectory'] is None
        assert missing['failure'].startswith('backend_error'), missing['failure']
    finally:
        assert io.set_param('backend', 'kinematic').successful
    assert io.planner_status(lambda v: int(v['time_jumps']) >= 1,
                             'time jump counted') is not None


def test_plan_in_flight_when_time_jumps_back_is_dropped(io: Io) -> None:
    """A replay restarts while a (slow) plan runs: that plan's answer belongs to the old
    run and is never published; the next frame is planned on the new run's odometry."""
    with io.silent_openai_backend(2.0, listening=True):
        io.drive(284.0, 291.0, speed=1.0, yaw_rate=0.0)
        io.records.clear()
        io.diagnostics.clear()
        io.camera.publish(make_image(290.0))
        io.planner_status(lambda v: float(v['planning_for_s']) > 0.3, 'plan in flight',
                          timeout=10)
        io.drive(250.0, 256.0, speed=2.5, yaw_rate=0.0)   # the run restarts at 250 s
        io.planner_status(lambda v: int(v['discarded_after_time_jump']) >= 1,
                          'the old plan discarded', timeout=10)
        assert not [m for m in io.records.messages
                    if decode_reasoning(m.data)['stamp'] == 290.0]
    io.camera.publish(make_image(255.0))
    record = io.record_for(255.0)
    assert record['failure'] is None, record['failure']
    assert record['history']['speeds'] == pytest.approx([2.5] * 5)


def test_non_finite_odometry_is_rejected_and_counted(io: Io) -> None:
    bad = odometry_track(256.05, 256.05, speed=1.0, yaw_rate=0.0)[0]
    bad.twist.twist.linear.x = float('nan')
    io.odom.publish(bad)
    io.diagnostics.clear()
    io.planner_status(lambda v: int(v['odometry_rejected']) >= 1,
                      'rejected odometry counted')
    io.camera.publish(make_image(256.0))
    record = io.record_for(256.0)
    assert record['failure'] is None, record['failure']
    assert all(v == pytest.approx(2.5) for v in record['history']['speeds'])
