"""planner_node with frames in flight against a pool of model servers, over real DDS.

One graph (--no-segment, raw image, backend openai, max_in_flight 4) whose base_url lists a
port nobody listens on and two loopback stand-ins that answer after 0.5 s: four frames sent
at once are all planned (none superseded), together in about one server delay, and the
planner's /diagnostics count the dead server's failures.
"""

from __future__ import annotations

import copy
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image
from std_msgs.msg import String

from offemma_msgs_py import decode_reasoning
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS

from .conftest import (
    GraphProcess,
    RosProbe,
    diag_status,
    diag_values,
    make_image,
    odometry_track,
    plan_until_answered,
    planned_record_stamp,
    serve_graph,
)

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'bench'))

from standin_server import StandinServer

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = '/offemma_scale'
CAMERA = '/scale_camera/image_raw'
ODOM = '/scale/odom'
IN_FLIGHT = 4
DELAY_S = 1.0


def dead_url() -> str:
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return f'http://127.0.0.1:{sock.getsockname()[1]}/v1'


@pytest.fixture(scope='module')
def servers() -> Iterator[list[StandinServer]]:
    started = [StandinServer(DELAY_S).__enter__() for _ in range(2)]
    yield started
    for server in started:
        server.close()


@pytest.fixture(scope='module')
def graph(servers: list[StandinServer]) -> Iterator[GraphProcess]:
    urls = ', '.join([dead_url(), *(server.base_url for server in servers)])
    yield from serve_graph([
        '--no-segment', '--namespace', NS.strip('/'), '--backend', 'openai',
        '--set', 'planner_node:model=standin',
        '--set', f'planner_node:openai.base_url={urls}',
        '--set', 'planner_node:openai.retries=0',
        '--set', 'planner_node:visual_prompt=raw',
        '--set', f'planner_node:max_in_flight={IN_FLIGHT}',
        # K frames back to back, as the replay sends them: read RELIABLE as the replay's
        # own graph does (BEST_EFFORT may drop some of a burst; a camera driver's next
        # frame replaces a lost one, a burst's does not)
        '--set', 'planner_node:input_qos=reliable',
        '--set', 'planner_node:history.wait_s=2.0',
        '--set', 'planner_node:diagnostics.period_s=0.25',
        '--remap', f'/pylon_camera_node/image_raw:={CAMERA}',
        '--remap', f'/odometry/filtered:={ODOM}',
    ])


def test_frames_in_flight_over_a_server_pool(graph: GraphProcess, probe: RosProbe,
                                             servers: list[StandinServer]) -> None:
    # K frames written back to back: the writer keeps them all until they are delivered
    # (as the replay's writer does with --in-flight K)
    camera_qos = copy.copy(IMAGE_QOS)
    camera_qos.depth = IN_FLIGHT
    camera = probe.publisher(Image, CAMERA, camera_qos)
    odom = probe.publisher(Odometry, ODOM, ODOMETRY_QOS)
    records = probe.collect(String, f'{NS}/offemma/planner/reasoning', PLAN_QOS)
    diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 10)
    probe.wait_matched(camera, odom, records, diagnostics)
    plan_until_answered(camera, odom, 50.0, (records, planned_record_stamp))

    stamps = [100.0 + 0.25 * i for i in range(IN_FLIGHT)]
    for msg in odometry_track(94.0, stamps[-1] + 0.3, speed=2.0, yaw_rate=0.1):
        odom.publish(msg)
    time.sleep(0.3)
    before = sum(server.requests for server in servers)
    started = time.monotonic()
    for stamp in stamps:
        camera.publish(make_image(stamp))
    answered = {}
    for stamp in stamps:
        msg = records.wait_for(lambda m, s=stamp: abs(decode_reasoning(m.data)['stamp'] - s)
                               < 1e-6, 30.0, f'record of {stamp}')
        answered[stamp] = decode_reasoning(msg.data)
    elapsed = time.monotonic() - started
    assert all(r['failure'] is None and r['trajectory'] for r in answered.values()), [
        r['failure'] for r in answered.values()]
    # planned side by side: well under four server delays one after the other
    assert elapsed < 2.5 * DELAY_S, elapsed  # one after the other: 4 DELAY_S at least
    assert max(server.max_active for server in servers) >= 2
    assert sum(server.requests for server in servers) - before == IN_FLIGHT

    def answered_requests(values: dict[str, str]) -> int:
        return int(values.get('server_1_requests', 0)) + int(values.get('server_2_requests', 0))

    array = diagnostics.wait_for(
        lambda a: (s := diag_status(a, 'planner_node: planner')) is not None
        and answered_requests(diag_values(s)) > IN_FLIGHT, 10.0, 'pool counters')
    values = diag_values(diag_status(array, 'planner_node: planner'))
    assert values['servers'] == '3'
    assert int(values['server_0_failures']) >= 1  # the dead one, tried and passed over
    assert values['server_1_failures'] == values['server_2_failures'] == '0'
    servers_status = diag_status(array, 'planner_node: model servers')
    assert servers_status is not None
    assert values['max_in_flight'] == str(IN_FLIGHT)
