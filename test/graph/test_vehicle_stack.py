"""Beside a vehicle stack, over DDS between processes: BEST_EFFORT camera and odometry
publishers (as camera drivers publish) get paths; the Path is in the odometry frame, its
first pose the odometry pose of its stamp at the vehicle's yaw; a camera that stops gives
one stop path and an ERROR status naming the input, then planning recovers."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from offemma_msgs_py import quaternion_to_yaw
from offemma_msgs_py.qos import PLAN_QOS

from .conftest import (
    GraphProcess,
    RosProbe,
    diag_status,
    header_stamp,
    level_of,
    odometry_track,
    plan_until_answered,
    serve_graph,
)

NS = '/stack'
CAMERA = f'{NS}/front/image_raw'
ODOM = f'{NS}/odom'
SPEED, YAW_RATE, START = 2.0, 0.2, 44.0
#: How camera drivers and many odometry sources publish (rclpy's sensor-data profile).
BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                         reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.fixture(scope='module')
def graph() -> Iterator[GraphProcess]:
    yield from serve_graph([
        '--no-segment', '--namespace', NS.strip('/'), '--backend', 'kinematic',
        '--set', 'planner_node:visual_prompt=raw', '--set', 'planner_node:samples=1',
        '--set', 'planner_node:history.wait_s=3.0',
        '--set', 'planner_node:diagnostics.period_s=0.25',
        '--set', 'planner_node:input_timeout_s=1.0',
        '--remap', f'/pylon_camera_node/image_raw:={CAMERA}',
        '--remap', f'/odometry/filtered:={ODOM}',
    ])


def _pose(msg: Odometry) -> tuple[float, float, float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return p.x, p.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)


def test_best_effort_inputs_get_a_path_in_the_odometry_frame(graph: GraphProcess,
                                                             probe: RosProbe) -> None:
    camera = probe.publisher(Image, CAMERA, BEST_EFFORT)
    odom = probe.publisher(Odometry, ODOM, BEST_EFFORT)
    paths = probe.collect(Path, f'{NS}/offemma/planner/path', PLAN_QOS)
    diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 10)
    probe.wait_matched(camera, odom, paths, diagnostics)
    first = START + 6.0
    stamp, (path,) = plan_until_answered(camera, odom, first, (paths, header_stamp),
                                         speed=SPEED, yaw_rate=YAW_RATE)
    assert path.header.frame_id == 'odom'   # the odometry's header frame (REP 105)
    track = odometry_track(first - 6.0, stamp + 1.0, SPEED, YAW_RATE)
    at_stamp = next(m for m in track if abs(header_stamp(m) - stamp) < 1e-6)
    x, y, yaw = _pose(at_stamp)
    head = path.poses[0].pose
    assert (head.position.x, head.position.y) == pytest.approx((x, y), abs=1e-6)
    assert quaternion_to_yaw(head.orientation.x, head.orientation.y, head.orientation.z,
                             head.orientation.w) == pytest.approx(yaw, abs=1e-6)
    # the kinematic plan keeps the arc the odometry drives: its end is the odometry 5 s on
    end = path.poses[-1].pose.position
    ahead = odometry_track(first - 6.0, stamp + 5.0, SPEED, YAW_RATE)[-1]
    assert (end.x, end.y) == pytest.approx(_pose(ahead)[:2], abs=0.05)

    # the camera (and odometry) stop: one stop path at the current pose, stamped now, ERROR
    paths.clear()
    diagnostics.clear()
    stopped = paths.wait_for(lambda m: header_stamp(m) > stamp + 1e3, timeout=10,
                             what='stop path')
    # the newest odometry plan_until_answered sent (its tries' stamps, then 0.5 s more)
    last = _pose(odometry_track(first - 6.0, first + 7 * 0.25 + 0.5, SPEED, YAW_RATE)[-1])
    assert stopped.header.frame_id == 'odom' and len(stopped.poses) >= 1
    assert all((p.pose.position.x, p.pose.position.y) == pytest.approx(last[:2], abs=1e-6)
               for p in stopped.poses)
    assert abs(header_stamp(stopped) - time.time()) < 30   # stamped now (wall time here)

    def planner_error(array: DiagnosticArray) -> bool:
        status = diag_status(array, 'planner_node: planner')
        return status is not None and level_of(status) == 2 and 'image input lost' in \
            status.message
    diagnostics.wait_for(planner_error, timeout=10, what='planner ERROR naming the image')
    image = diagnostics.wait_for(
        lambda a: (s := diag_status(a, 'planner_node: image input')) is not None
        and level_of(s) == 2, timeout=10, what='image input ERROR')
    assert 'lost' in diag_status(image, 'planner_node: image input').message
    time.sleep(1.5)
    assert sum(1 for m in paths.messages if len({(p.pose.position.x, p.pose.position.y)
                                                 for p in m.poses}) == 1) == 1   # one only

    # input returns: planning again, and the planner no longer ERROR
    again, _ = plan_until_answered(camera, odom, stamp + 20.0, (paths, header_stamp),
                                   speed=SPEED, yaw_rate=YAW_RATE)
    diagnostics.clear()
    diagnostics.wait_for(lambda a: (s := diag_status(a, 'planner_node: planner')) is not None
                         and level_of(s) != 2, timeout=10, what='planner recovered')
    assert again > stamp
    assert not math.isnan(again)
