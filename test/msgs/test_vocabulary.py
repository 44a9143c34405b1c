"""Odometry, Path, reasoning record, legend and params-file handling."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from offemma_msgs_py import (
    REASONING_SCHEMA,
    decode_reasoning,
    encode_reasoning,
    load_legend,
    make_header,
    odometry_to_ego_state,
    path_to_trajectory,
    quaternion_to_yaw,
    rclpy_types,
    sec_to_sec_nanosec,
    stamp_to_sec,
    trajectory_to_path,
    yaw_to_quaternion,
)
from offemma_msgs_py.config import load_node_params


def _odometry(types, stamp, x, y, yaw, speed, yaw_rate):
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    pose = types.Pose(position=types.Point(x=x, y=y, z=0.0),
                      orientation=types.Quaternion(x=qx, y=qy, z=qz, w=qw))
    if types.from_typestore:
        store = get_typestore(Stores.ROS2_JAZZY)
        pwc = store.types['geometry_msgs/msg/PoseWithCovariance'](pose=pose,
                                                                  covariance=np.zeros(36))
        twist = store.types['geometry_msgs/msg/Twist'](
            linear=types.Vector3(x=speed, y=0.0, z=0.0),
            angular=types.Vector3(x=0.0, y=0.0, z=yaw_rate))
        twc = store.types['geometry_msgs/msg/TwistWithCovariance'](twist=twist,
                                                                   covariance=np.zeros(36))
        return types.Odometry(header=make_header(types, stamp, 'odom'), child_frame_id='base_link',
                              pose=pwc, twist=twc)
    msg = types.Odometry(header=make_header(types, stamp, 'odom'), child_frame_id='base_link')
    msg.pose.pose = pose
    msg.twist.twist.linear.x = speed
    msg.twist.twist.angular.z = yaw_rate
    return msg


def test_stamp_split_round_trips():
    for seconds in (0.0, 1.5, 1581624663.149, 12.999999999):
        sec, nanosec = sec_to_sec_nanosec(seconds)
        assert 0 <= nanosec < 1_000_000_000
        assert abs(sec + nanosec * 1e-9 - seconds) < 1e-6


@pytest.mark.parametrize('yaw', [-3.0, -1.0, 0.0, 0.5, 3.1])
def test_yaw_quaternion_round_trip(yaw):
    assert quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(yaw)


def test_odometry_to_ego_state(types):
    state = odometry_to_ego_state(_odometry(types, 10.25, 3.0, -2.0, 0.7, 2.5, 0.1))
    assert state.stamp == pytest.approx(10.25)
    assert (state.x, state.y) == (3.0, -2.0)
    assert state.yaw == pytest.approx(0.7)
    assert (state.speed, state.yaw_rate) == (2.5, 0.1)


def test_odometry_with_nan_is_rejected():
    with pytest.raises(ValueError, match='non-finite'):
        odometry_to_ego_state(_odometry(rclpy_types(), 1.0, math.nan, 0.0, 0.0, 1.0, 0.0))


def test_path_round_trip(types):
    xy = np.array([[1.0, 0.0], [2.0, 0.5], [2.8, 1.5]])
    msg = trajectory_to_path(types, xy, 100.5, 'base_link', dt=1.0)
    assert msg.header.frame_id == 'base_link'
    assert stamp_to_sec(msg.header.stamp) == pytest.approx(100.5)
    assert len(msg.poses) == 4
    assert stamp_to_sec(msg.poses[3].header.stamp) == pytest.approx(103.5)
    np.testing.assert_allclose(path_to_trajectory(msg), xy)
    # headings follow the path
    first = msg.poses[1].pose.orientation
    assert quaternion_to_yaw(first.x, first.y, first.z, first.w) == pytest.approx(
        math.atan2(0.5, 1.0))


def _record(**over):
    record = {'stamp': 1.0, 'frame_id': 'base_link', 'backend': 'kinematic', 'model': 'm',
              'method': 'cot-sc', 'samples': 2, 'trajectory': [[1.0, 0.0]], 'failure': None,
              'timings_ms': {'total': 1.0},
              'chains': [{'index': 0, 'text': 'x', 'actions': [[1.0, 0.0]],
                          'trajectory': [[1.0, 0.0]], 'failure': None}]}
    record.update(over)
    return record


def test_reasoning_round_trip_and_nan_becomes_null():
    text = encode_reasoning(_record(trajectory=[[float('nan'), 1.0]]))
    record = decode_reasoning(text)
    assert record['schema'] == REASONING_SCHEMA
    assert record['trajectory'] == [[None, 1.0]]


@pytest.mark.parametrize(('text', 'message'), [
    ('not json', 'not JSON'),
    ('[1, 2]', 'not a JSON object'),
    (json.dumps({'schema': 'other/1'}), 'unknown reasoning schema'),
    (json.dumps({'schema': 'offemma.reasoning/2'}), 'unknown reasoning schema'),
    (json.dumps({'schema': 'offemma.reasoning/1.3'}), 'lacks'),
])
def test_reasoning_decode_errors(text, message):
    with pytest.raises(ValueError, match=message):
        decode_reasoning(text)


def test_reasoning_encode_requires_fields():
    record = _record()
    del record['chains'][0]['failure']
    with pytest.raises(ValueError, match='chain lacks failure'):
        encode_reasoning(record)


def test_legend_is_consistent():
    legend = load_legend()
    assert legend.by_name('grass').group == 'traversable'
    assert legend.by_name('sky').group == 'sky'
    mask = legend.colorize(np.array([[1, 2], [3, 7]], dtype=np.uint8))
    assert tuple(mask[0, 1]) == legend.by_name('grass').color
    text = legend.prompt_text()
    assert 'grass' in text and 'obstacle' in text and 'unknown' not in text


def test_legend_rejects_duplicate_colours(tmp_path):
    path = tmp_path / 'legend.yaml'
    path.write_text('labels:\n  - {id: 1, name: a, color: [1, 2, 3], group: sky}\n'
                    '  - {id: 2, name: b, color: [1, 2, 3], group: sky}\n')
    with pytest.raises(ValueError, match='colours must be unique'):
        load_legend(path)


def test_params_file_wildcard_namespace_and_flattening(tmp_path):
    path = tmp_path / 'p.yaml'
    path.write_text(
        '/**:\n  ros__parameters:\n    use_sim_time: true\n    samples: 1\n'
        'planner_node:\n  ros__parameters:\n    samples: 3\n    fusion:\n      rule: robust\n'
        '/car/planner_node:\n  ros__parameters:\n    samples: 7\n')
    assert load_node_params('planner_node', path) == {
        'use_sim_time': True, 'samples': 3, 'fusion.rule': 'robust'}
    assert load_node_params('planner_node', path, namespace='car')['samples'] == 7


def test_a_node_in_any_namespace_section_applies_in_every_namespace(tmp_path):
    """`/**/planner_node` (the shipped file's form) as rcl applies it: in the root namespace
    and under a namespace alike, below a namespaced section."""
    path = tmp_path / 'p.yaml'
    path.write_text('/**/planner_node:\n  ros__parameters:\n    samples: 4\n'
                    '/**/segment_node:\n  ros__parameters:\n    queue_size: 2\n'
                    '/car/planner_node:\n  ros__parameters:\n    method: zero-shot\n')
    for namespace in ('', 'car', 'fleet/car2'):
        assert load_node_params('planner_node', path, namespace)['samples'] == 4
        assert 'samples' not in load_node_params('segment_node', path, namespace)
    assert load_node_params('planner_node', path, 'car')['method'] == 'zero-shot'
    assert 'method' not in load_node_params('planner_node', path, 'fleet/car2')


def test_shipped_params_file_has_both_nodes():
    assert load_node_params('planner_node')['method'] == 'cot-sc'
    assert 'image_topic' in load_node_params('segment_node')


def test_missing_config_file_is_named():
    with pytest.raises(FileNotFoundError, match=r'nope\.yaml'):
        load_node_params('planner_node', 'nope.yaml')


def test_a_bare_config_name_is_never_read_from_the_working_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A broken legend.yaml or params file where `ros2 launch` is started changes nothing:
    bare names come from the config directory; a file here is used only when named as a path."""
    from offemma_msgs_py.config import config_dir, config_path, load_yaml

    monkeypatch.chdir(tmp_path)
    (tmp_path / 'legend.yaml').write_text('{ this is: [not yaml\n')
    (tmp_path / 'only_here.yaml').write_text('a: 1\n')
    assert config_path('legend.yaml') == config_dir() / 'legend.yaml'
    assert load_yaml('legend.yaml')   # the installed one, parsed
    assert config_path('./only_here.yaml') == Path('./only_here.yaml')
    assert load_yaml(str(tmp_path / 'only_here.yaml')) == {'a': 1}
    with pytest.raises(FileNotFoundError, match=r'give \./only_here\.yaml'):
        config_path('only_here.yaml')
    with pytest.raises(FileNotFoundError, match='not found'):
        config_path('./missing.yaml')
    # the config directory's own sub-folders, and a user's folder where it has none
    assert config_path('prompts/offroad.yaml') == config_dir() / 'prompts' / 'offroad.yaml'
    (tmp_path / 'mine').mkdir()
    (tmp_path / 'mine' / 'my.params.yaml').write_text('b: 2\n')
    assert load_yaml('mine/my.params.yaml') == {'b': 2}
