"""The plain parts of running beside a vehicle stack: the lost-input rule, the Path's frame,
the lifecycle phases, incompatible-QoS counting and the topics the node resolves."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from offemma_msgs_py import topics
from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_msgs_py.ego import EgoState
from offemma_msgs_py.lifecycle_phase import ACTIVE, INACTIVE, UNCONFIGURED, LifecyclePhase
from offemma_msgs_py.qos_events import IncompatibleQos
from offemma_planner.node.declared_parameters import resolve_topic_overrides
from offemma_planner.node.input_watch import InputWatch
from offemma_planner.node.outputs import path_frame_of
from offemma_planner.node.params import node_value_problem
from offemma_planner.node.path_frame import (
    ORIGIN,
    EgoPose,
    in_odometry_frame,
    path_poses,
    pose_at,
    stop_poses,
)
from offemma_planner.node.planner_switch import PlannerSwitch


def test_a_silent_input_gives_one_stop_then_recovers() -> None:
    watch = InputWatch(timeout_s=1.0)
    assert not watch.check(100.0).lost            # nothing received yet: awaited, not lost
    watch.received('image', 0.0)
    watch.received('odometry', 0.0)
    assert not watch.check(0.9).lost
    first = watch.check(1.2)
    assert first.publish_stop and [name for name, _ in first.lost] == ['image', 'odometry']
    assert 'image input lost: no message for 1.2 s' in first.message
    assert watch.check(1.5).lost and not watch.check(1.5).publish_stop   # one stop path
    watch.received('image', 1.6)
    still = watch.check(1.7)
    assert [name for name, _ in still.lost] == ['odometry'] and not still.publish_stop
    watch.received('odometry', 1.8)
    assert not watch.check(1.9).lost and not watch.stopped
    assert watch.check(3.0).publish_stop                  # lost again: another stop path
    assert watch.check_only(3.0)
    off = InputWatch(timeout_s=0.0)
    off.received('image', 0.0)
    assert not off.check(1e6).lost                        # 0: the rule is off


def _state(t: float, x: float, y: float, yaw: float) -> EgoState:
    return EgoState(stamp=t, x=x, y=y, yaw=yaw, speed=1.0, yaw_rate=0.0)


def test_the_ego_pose_is_interpolated_at_the_stamp_across_the_yaw_wrap() -> None:
    states = [_state(0.0, 0.0, 0.0, math.pi - 0.1), _state(1.0, 2.0, 4.0, -math.pi + 0.1)]
    mid = pose_at(states, 0.5)
    assert mid is not None and (mid.x, mid.y) == (1.0, 2.0)
    assert abs(abs(mid.yaw) - math.pi) < 1e-9             # the short way round, not through 0
    ahead = pose_at(states, 3.0)   # past the newest: driven on 2 s at 1 m/s, no turn
    assert ahead is not None and (ahead.x, ahead.y) == pytest.approx((2.0 - 2.0 * math.cos(0.1),
                                                                      4.0 - 2.0 * math.sin(0.1)))
    turning = EgoState(stamp=0.0, x=0.0, y=0.0, yaw=0.0, speed=1.0, yaw_rate=0.5)
    arc = pose_at([turning], 2 * math.pi)   # half a circle of radius 2
    assert arc is not None and (arc.x, arc.y) == pytest.approx((0.0, 4.0), abs=1e-9)
    assert pose_at(states, -1.0) == EgoPose(0.0, 0.0, math.pi - 0.1)
    assert pose_at([], 0.0) is None


def test_the_plan_is_moved_by_the_ego_pose_first_pose_at_the_vehicles_yaw() -> None:
    plan = np.array([[1.0, 0.0], [2.0, 1.0]])
    ego = EgoPose(-19.1, 14.1, math.pi / 2)
    poses = path_poses(plan, ego)
    assert np.allclose(poses[:, :2], [[-19.1, 14.1], [-19.1, 15.1], [-20.1, 16.1]])
    assert poses[0, 2] == pytest.approx(math.pi / 2)                   # the vehicle's yaw
    assert poses[1, 2] == pytest.approx(math.atan2(1.0, -1.0))         # along the path
    assert poses[2, 2] == pytest.approx(poses[1, 2])                   # the last segment's
    base = path_poses(plan, ORIGIN)   # the base form: the plan itself, exactly
    assert base[1:, :2].tolist() == plan.tolist() and base[0].tolist() == [0.0, 0.0, 0.0]
    assert stop_poses(ego).tolist() == [[-19.1, 14.1, math.pi / 2]] * 2


def test_base_frame_naming_the_odometry_frame_moves_never_relabels() -> None:
    assert in_odometry_frame('odometry', 'base_link', 'odom')
    assert not in_odometry_frame('base', 'base_link', 'odom')
    assert in_odometry_frame('base', 'odom', 'odom')
    with pytest.raises(ValueError, match='path_frame'):
        in_odometry_frame('map', 'base_link', 'odom')
    ego = EgoPose(1.0, 2.0, 0.3)
    assert path_frame_of('odometry', 'base_link', 'odom', ego).frame_id == 'odom'
    assert path_frame_of('odometry', 'base_link', '', ego).frame_id == 'odom'   # REP 105
    assert path_frame_of('base', 'base_link', 'odom', ego).ego == ORIGIN
    assert path_frame_of('odometry', 'base_link', 'odom', None).frame_id == 'base_link'
    assert node_value_problem('path_frame', 'map') and not node_value_problem('path_frame', 'base')
    assert node_value_problem('input_qos', 'fast') and not node_value_problem('samples', 3)


def test_lifecycle_phases_and_a_failed_configure() -> None:
    phase: LifecyclePhase[str] = LifecyclePhase()
    assert phase.phase == UNCONFIGURED and phase.status('n', 'n')['level'] == WARN

    def broken() -> str:
        raise FileNotFoundError('no model at /m')
    assert not phase.configure(broken)
    status = phase.status('n', 'n')
    assert phase.phase == UNCONFIGURED and status['level'] == ERROR
    assert 'FileNotFoundError: no model at /m' in status['message']
    assert phase.configure(lambda: 'model') and phase.phase == INACTIVE and not phase.failure
    phase.activate()
    assert phase.active and phase.phase == ACTIVE and phase.status('n', 'n') is None
    phase.deactivate()
    assert phase.status('n', 'n')['message'].startswith('inactive')
    assert phase.cleanup() == 'model' and phase.built is None and phase.phase == UNCONFIGURED


def test_unconfigured_parameter_changes_are_checked_not_built() -> None:
    switch = PlannerSwitch(backend_factory=lambda _cfg: pytest.fail('nothing is built'))
    params = {'method': 'cot-sc', 'samples': 5}
    assert switch.check(None, params, {'samples': 3}) is None
    assert 'method' in str(switch.check(None, params, {'method': 'telepathy'}))
    assert switch.check(None, params, {}, ['path_frame = map']) == 'path_frame = map'


def test_incompatible_qos_events_are_counted_by_topic() -> None:
    events = IncompatibleQos()
    assert events.status('n: input QoS', 'n')['level'] == OK
    events.add('/camera', 1, 'RELIABILITY')
    events.add('/camera', 2, 'RELIABILITY')
    status = events.status('n: input QoS', 'n')
    assert status['level'] == WARN and '/camera: RELIABILITY' in status['message']
    assert status['values']['incompatible_qos /camera'] == 'RELIABILITY (2)'
    assert events.total() == 2


def test_topics_are_resolved_and_camera_info_follows_the_camera() -> None:
    overrides = {'image_topic': Parameter('image_topic', value='/front/image_raw')}
    resolved = resolve_topic_overrides(overrides, lambda name: name.replace('/odometry/', '/car/'))
    assert resolved == {'odometry_topic': '/car/filtered', 'image_topic': '/front/image_raw',
                        'camera_info_topic': '/front/camera_info'}
    assert overrides['camera_info_topic'].value == '/front/camera_info'
    given = {'camera_info_topic': Parameter('camera_info_topic', value='/info')}
    assert resolve_topic_overrides(given, str)['camera_info_topic'] == '/info'
    assert topics.compressed_topic('/front/image_raw') == '/front/image_raw/compressed'
    assert topics.compressed_topic('/a/compressed') == '/a/compressed'
    assert topics.camera_info_topic('/pylon_camera_node/image_raw') == topics.CAMERA_INFO
