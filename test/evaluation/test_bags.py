"""Reading bags: every format the generator writes, and bad bags refused in one clear line."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from offemma_msgs_py import compressed_to_rgb, image_to_rgb, typestore_types
from offemma_planner.evaluation.bags import BagError, TopicSelection, index_bags, iter_frames
from offemma_planner.evaluation.make_bag import BagSpec, frame_times, make_bag
from offemma_planner.evaluation.make_bag import main as make_bag_main
from offemma_planner.replay import cli

SMALL = {'width': 240, 'height': 150}


@pytest.mark.parametrize('fmt', ['ros1', 'mcap', 'sqlite3'])
def test_generated_bags_index_with_exact_ground_truth(bag_dir: Path, fmt: str):
    spec = BagSpec(fmt=fmt, frames=4, drive='arc', speed=2.0, curvature=0.1, **SMALL)
    path = make_bag(bag_dir / f'gt_{fmt}{".bag" if fmt == "ros1" else ""}', spec).path
    index = index_bags([path])
    assert index.ros1 == (fmt == 'ros1')
    assert len(index.frames) == 4
    stamps = np.array([f.stamp for f in index.frames]) - index.odometry.t[0]
    np.testing.assert_allclose(stamps, frame_times(spec), atol=1e-6)
    # an arc of radius 10 m at 2 m/s: the pose after t seconds lies on the circle
    t = index.odometry.t - index.odometry.t[0]
    x, y = index.odometry.x, index.odometry.y
    np.testing.assert_allclose(x, 10.0 * np.sin(0.2 * t), atol=1e-5)
    np.testing.assert_allclose(y, 10.0 * (1 - np.cos(0.2 * t)), atol=1e-5)
    np.testing.assert_allclose(index.odometry.yaw, 0.2 * t, atol=1e-6)
    assert index.camera_info is not None
    refs = list(iter_frames(index, {1, 3}))
    assert [r.index for r, _ in refs] == [1, 3]
    rgb = image_to_rgb(refs[0][1])
    assert rgb.shape == (SMALL['height'], SMALL['width'], 3)
    sky, ground = rgb[2].mean(axis=0), rgb[-2].mean(axis=0)
    assert sky[2] > sky[0] and not np.allclose(sky, ground, atol=10)


def test_rendered_view_is_consistent_with_the_odometry(bag_dir: Path):
    # turning left: the scene seen one second later is rotated, so the images differ,
    # and the same pose always renders the same image
    spec = BagSpec(fmt='mcap', frames=11, drive='arc', curvature=0.2, **SMALL)
    index = index_bags([make_bag(bag_dir / 'turn', spec).path])
    images = {r.index: image_to_rgb(m) for r, m in iter_frames(index, {0, 10})}
    assert np.abs(images[0].astype(int) - images[10].astype(int)).mean() > 1.0


def test_compressed_images_are_accepted(bag_dir: Path):
    path = make_bag(bag_dir / 'jpeg', BagSpec(fmt='mcap', frames=2, compressed_images=True,
                                             **SMALL)).path
    index = index_bags([path])
    assert index.compressed
    _, msg = next(iter_frames(index, {0}))
    assert compressed_to_rgb(msg).shape == (SMALL['height'], SMALL['width'], 3)


def test_split_bags_are_merged_in_time(bag_dir: Path):
    spec = BagSpec(fmt='ros1', frames=3, **SMALL)
    first = make_bag(bag_dir / 'part0.bag', spec).path
    second = make_bag(bag_dir / 'part1.bag', BagSpec(fmt='ros1', frames=3, lead_in_s=20.0,
                                                     **SMALL)).path
    index = index_bags([second, first])
    stamps = [f.stamp for f in index.frames]
    assert len(stamps) == 6 and stamps == sorted(stamps)
    assert set(index.per_file) == {str(first), str(second)}


def run_cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = cli.main(argv)
    return code, capsys.readouterr().err.strip()


def assert_refused(bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                   *needles: str) -> str:
    out = tmp_path / 'out'
    code, err = run_cli([str(bag), '--out', str(out), '--no-progress'], capsys)
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith('offemma-replay: error: ')
    for needle in (str(bag), *needles):
        assert needle in lines[0]
    assert not out.exists()
    return lines[0]


def test_missing_topic(bag_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    bag = make_bag(bag_dir / 'other_odom.bag', BagSpec(fmt='ros1', frames=2,
                                                       odometry_topic='/vectornav/Odom',
                                                       **SMALL)).path
    line = assert_refused(bag, tmp_path, capsys, '/odometry/filtered', 'not found')
    assert '/vectornav/Odom' in line   # says what the bag has


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert_refused(tmp_path / 'nope.bag', tmp_path, capsys, 'no such file')


def test_empty_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    bag = tmp_path / 'empty.bag'
    bag.write_bytes(b'')
    assert_refused(bag, tmp_path, capsys, 'not a readable bag')


@pytest.mark.parametrize('which', ['small_ros1_bag', 'small_mcap_bag'])
def test_truncated_file(which: str, request: pytest.FixtureRequest, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]):
    source: Path = request.getfixturevalue(which)
    data_file = source if source.is_file() else next(source.glob('*.mcap'))
    cut = tmp_path / data_file.name
    cut.write_bytes(data_file.read_bytes()[: data_file.stat().st_size * 2 // 3])
    assert_refused(cut, tmp_path, capsys, 'not a readable bag')


def _write_mcap(path: Path, topics: list[tuple[str, str]], write_messages: bool) -> Path:
    store = get_typestore(Stores.ROS2_JAZZY)
    types = typestore_types(store)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic, msgtype in topics:
            conn = writer.add_connection(topic, msgtype, typestore=store)
            if write_messages and msgtype == 'std_msgs/msg/String':
                writer.write(conn, 1, store.serialize_cdr(types.String(data='x'), msgtype))
    return path


def test_unknown_message_type(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    bag = _write_mcap(tmp_path / 'wrongtype', [('/pylon_camera_node/image_raw',
                                                'std_msgs/msg/String')], True)
    assert_refused(bag, tmp_path, capsys, '/pylon_camera_node/image_raw', 'std_msgs/msg/String',
                   'expected sensor_msgs/msg/Image')


def test_topic_without_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    bag = _write_mcap(tmp_path / 'silent', [
        ('/pylon_camera_node/image_raw', 'sensor_msgs/msg/Image'),
        ('/pylon_camera_node/camera_info', 'sensor_msgs/msg/CameraInfo'),
        ('/odometry/filtered', 'nav_msgs/msg/Odometry')], False)
    assert_refused(bag, tmp_path, capsys, 'has no messages')


def test_topics_are_options(bag_dir: Path):
    bag = bag_dir / 'other_odom.bag'
    if not bag.exists():
        make_bag(bag, BagSpec(fmt='ros1', frames=2, odometry_topic='/vectornav/Odom', **SMALL))
    index = index_bags([bag], TopicSelection(odometry='/vectornav/Odom'))
    assert len(index.frames) == 2
    with pytest.raises(BagError, match='/nope not found'):
        index_bags([bag], TopicSelection(camera='/nope', odometry='/vectornav/Odom'))


def test_make_bag_refuses_to_overwrite_and_bad_options(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]):
    out = tmp_path / 'x.bag'
    assert make_bag_main([str(out), '--frames', '1', '--width', '64', '--height', '40']) == 0
    size = out.stat().st_size
    assert make_bag_main([str(out), '--frames', '1']) == 2
    assert 'exists' in capsys.readouterr().err
    assert out.stat().st_size == size
    assert make_bag_main([str(tmp_path / 'y.bag'), '--frames', '0']) == 2
    assert make_bag_main([str(tmp_path / 'z'), '--format', 'mcap', '--compression', 'bz2']) == 2
    assert not (tmp_path / 'y.bag').exists() and not (tmp_path / 'z').exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['x.bag']   # no temp files left


def test_drives_curvature_profiles():
    from offemma_planner.evaluation.drives import Drive

    t = np.linspace(0, 8, 9)
    s = Drive('s-curve', speed=2.0, curvature=0.1, period_s=8.0, duration_s=8.0).sample(t)
    np.testing.assert_allclose(s.yaw_rate, 2.0 * 0.1 * np.sin(2 * math.pi * t / 8), atol=1e-12)
    straight = Drive('straight', speed=3.0, duration_s=8.0).sample(t)
    np.testing.assert_allclose(straight.x, 3.0 * t, atol=1e-9)
    np.testing.assert_allclose(straight.y, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match='unknown drive'):
        Drive('zigzag')


@pytest.mark.parametrize('extra, needle', [
    (['--config', 'no-such-params.yaml'], 'no-such-params.yaml'),
    (['--replay-config', 'no-such-replay.yaml'], 'no-such-replay.yaml'),
    (['--matrix', 'no-such-matrix.yaml'], 'no-such-matrix.yaml'),
    (['--stride', '0'], '--stride'),
    (['--samples', '0'], '--samples'),
])
def test_bad_options_are_refused_before_anything_is_written(
        small_ros1_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        extra: list[str], needle: str):
    out = tmp_path / 'out'
    code, err = run_cli([str(small_ros1_bag), '--out', str(out), '--no-progress', *extra],
                        capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and needle in err
    assert not out.exists()


def test_zero_header_stamps_fall_back_to_log_time(small_mcap_bag: Path, tmp_path: Path):
    # some recorders leave header stamps zero: frames and odometry then go by log time,
    # and the replay republishes them with that stamp
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message

    from offemma_planner.replay.wire import odometry_cdr, wire_image

    store = get_typestore(Stores.ROS2_JAZZY)
    zeroed = tmp_path / 'zeroed'
    from rosbags.highlevel import AnyReader

    with AnyReader([small_mcap_bag]) as reader, \
            Writer(zeroed, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {c.id: writer.add_connection(c.topic, c.msgtype, typestore=store)
                 for c in reader.connections}
        for conn, log_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
            writer.write(conns[conn.id], log_ns, store.serialize_cdr(msg, conn.msgtype))
    original, index = index_bags([small_mcap_bag]), index_bags([zeroed])
    assert [f.stamp_ns for f in index.frames] == [f.stamp_ns for f in original.frames]
    np.testing.assert_allclose(index.odometry.t, original.odometry.t)
    ref, msg = next(iter_frames(index, {2}))
    assert msg.header.stamp.sec == 0
    image = wire_image(msg, False, ref.stamp_ns)
    assert image.header.stamp.sec * 10**9 + image.header.stamp.nanosec == ref.stamp_ns
    odom = deserialize_message(odometry_cdr(index.odometry_msgs[5], index.odometry_stamps_ns[5]),
                               Odometry)
    assert odom.header.stamp.sec * 10**9 + odom.header.stamp.nanosec == \
        index.odometry_stamps_ns[5] == original.odometry_stamps_ns[5]


@pytest.mark.parametrize('compression', ['bz2', 'lz4', 'none'])
def test_ros1_index_reads_what_the_bag_holds(bag_dir: Path, compression: str):
    # the index pass decompresses ROS1 chunks only up to each frame's stamp; what it finds
    # must be what rosbags' own reader deserialises from the whole bag
    from rosbags.highlevel import AnyReader

    path = make_bag(bag_dir / f'chunks_{compression}.bag',
                    BagSpec(fmt='ros1', frames=5, compression=compression, **SMALL)).path
    index = index_bags([path])
    with AnyReader([path]) as reader:
        decoded = {topic: [reader.deserialize(raw, conn.msgtype)
                           for conn, _, raw in reader.messages(
                               connections=[c for c in reader.connections if c.topic == topic])]
                   for topic in {c.topic for c in reader.connections}}

    def ns(msg: object) -> int:
        stamp = msg.header.stamp  # type: ignore[attr-defined]
        return int(stamp.sec) * 10**9 + int(stamp.nanosec)
    assert [f.stamp_ns for f in index.frames] == \
        [ns(m) for m in decoded['/pylon_camera_node/image_raw']]
    odometry = decoded['/odometry/filtered']
    assert index.odometry_stamps_ns == [ns(m) for m in odometry]
    np.testing.assert_array_equal(index.odometry.x, [m.pose.pose.position.x for m in odometry])
    assert index.camera_info.K.tolist() == decoded['/pylon_camera_node/camera_info'][0].K.tolist()
    assert index.per_file[str(path)]['/pylon_camera_node/camera_info'] == 5
    # the frame pass reads only the wanted frames, with the pixels rosbags decodes
    frames = list(iter_frames(index, {1, 3}))
    assert [ref.index for ref, _ in frames] == [1, 3]
    for ref, msg in frames:
        expected = decoded['/pylon_camera_node/image_raw'][ref.index]
        assert ns(msg) == ref.stamp_ns
        np.testing.assert_array_equal(image_to_rgb(msg), image_to_rgb(expected))


@pytest.mark.parametrize('fmt', ['ros1', 'mcap'])
def test_frames_of_split_bags_come_in_time_order(bag_dir: Path, fmt: str):
    suffix = '.bag' if fmt == 'ros1' else ''
    late = make_bag(bag_dir / f'late_{fmt}{suffix}',
                    BagSpec(fmt=fmt, frames=3, lead_in_s=20.0, seed=1, **SMALL)).path
    early = make_bag(bag_dir / f'early_{fmt}{suffix}', BagSpec(fmt=fmt, frames=3, **SMALL)).path
    index = index_bags([late, early])
    wanted = {1, 2, 4}   # across the two parts
    frames = list(iter_frames(index, wanted))
    assert [ref.index for ref, _ in frames] == sorted(wanted)
    _, second_late = next(iter_frames(index_bags([late]), {1}))   # merged frame 4
    np.testing.assert_array_equal(image_to_rgb(frames[2][1]), image_to_rgb(second_late))
    assert [f.stamp_ns for f, _ in frames] == \
        [index.frames[i].stamp_ns for i in sorted(wanted)]
