"""replay.mcap: JPEGs scaled to the configured width, label ids and WireImages exact, bytes
taken off the wire (labels, chains) and the odometry CDR the replay builds as rclpy writes them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseWithCovariance,
    Quaternion,
    Twist,
    TwistWithCovariance,
    Vector3,
)
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from visualization_msgs.msg import Marker, MarkerArray

from offemma_msgs_py import image_to_numpy, make_header, rclpy_types
from offemma_msgs_py.image_wire import encode_image_message, wire_pixels
from offemma_planner.evaluation.bags import index_bags
from offemma_planner.replay import cli
from offemma_planner.replay.recorder import McapRecorder
from offemma_planner.replay.wire import first_marker_stamp_ns, odometry_cdr

TYPES = rclpy_types()


def _record(path: Path, jpeg_width: int) -> dict[str, object]:
    rng = np.random.default_rng(0)
    camera = wire_pixels(rng.integers(0, 256, (120, 192, 3), dtype=np.uint8), 'rgb8',
                         make_header(TYPES, 1.0, 'cam'))
    labels = wire_pixels(rng.integers(0, 20, (120, 192), dtype=np.uint8), 'mono8',
                         make_header(TYPES, 1.0, 'cam'))
    recorder = McapRecorder(path, 'jpeg', jpeg_width)
    recorder.write('/camera', camera, 1)
    recorder.write('/labels', labels, 1)
    assert recorder.close() == path
    with AnyReader([path]) as reader:
        messages = {conn.topic: reader.deserialize(raw, conn.msgtype)
                    for conn, _, raw in reader.messages()}
    messages['labels_sent'] = labels
    return messages


@pytest.mark.parametrize(('jpeg_width', 'size'), [(96, (96, 60)), (0, (192, 120)),
                                                  (500, (192, 120))])
def test_a_colour_image_is_a_jpeg_at_most_the_configured_width(tmp_path, jpeg_width, size):
    messages = _record(tmp_path / 'replay.mcap', jpeg_width)
    jpeg = cv2.imdecode(np.asarray(messages['/camera/compressed'].data), cv2.IMREAD_COLOR)
    assert (jpeg.shape[1], jpeg.shape[0]) == size


def test_label_ids_stay_raw_and_exact_at_their_own_size(tmp_path):
    messages = _record(tmp_path / 'replay.mcap', 96)
    np.testing.assert_array_equal(image_to_numpy(messages['/labels']),
                                  image_to_numpy(messages['labels_sent']))


def test_a_negative_width_is_refused(tmp_path):
    with pytest.raises(ValueError, match='must be >= 0'):
        McapRecorder(tmp_path / 'replay.mcap', 'jpeg', -1)


@pytest.mark.parametrize('width', ['-1', '9.5'])
def test_the_cli_refuses_a_width_that_is_no_pixel_count(small_ros1_bag, tmp_path, capsys,
                                                        width):
    out = tmp_path / 'out'
    if width == '9.5':   # argparse's own type check: exit 2 with its usage line
        with pytest.raises(SystemExit) as stop:
            cli.main([str(small_ros1_bag), '--out', str(out), '--record-jpeg-width', width])
        assert stop.value.code == 2
    else:
        assert cli.main([str(small_ros1_bag), '--out', str(out), '--no-progress',
                         '--record-jpeg-width', width]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and '--record-jpeg-width' in err
    assert not out.exists()


def _rclpy_odometry(msg, stamp_ns: int):
    """The reference: a bag's odometry built field by field as an rclpy message."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    sec, nanosec = divmod(stamp_ns, 10**9)
    return Odometry(
        header=TYPES.Header(stamp=TYPES.Time(sec=sec, nanosec=nanosec),
                            frame_id=msg.header.frame_id),
        child_frame_id=msg.child_frame_id,
        pose=PoseWithCovariance(
            pose=Pose(position=Point(x=p.x, y=p.y, z=p.z),
                      orientation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)),
            covariance=[float(v) for v in msg.pose.covariance]),
        twist=TwistWithCovariance(
            twist=Twist(linear=Vector3(x=lin.x, y=lin.y, z=lin.z),
                        angular=Vector3(x=ang.x, y=ang.y, z=ang.z)),
            covariance=[float(v) for v in msg.twist.covariance]))


@pytest.mark.parametrize('bag', ['small_ros1_bag', 'small_mcap_bag'])
def test_odometry_bytes_are_the_cdr_rclpy_writes(bag, request):
    index = index_bags([request.getfixturevalue(bag)])
    assert len(index.odometry_msgs) > 5
    for msg, stamp_ns in list(zip(index.odometry_msgs, index.odometry_stamps_ns,
                                         strict=True))[::7]:
        shifted = stamp_ns + 1234   # published at the stamp given, not its own
        assert odometry_cdr(msg, shifted) == serialize_message(_rclpy_odometry(msg, shifted))


def test_the_chains_log_time_is_read_from_their_cdr():
    header = make_header(TYPES, 12.25, 'base_link')
    markers = MarkerArray(markers=[Marker(header=header, id=k) for k in range(3)])
    assert first_marker_stamp_ns(serialize_message(markers)) == 12_250_000_000
    assert first_marker_stamp_ns(serialize_message(MarkerArray())) == 0
    assert first_marker_stamp_ns(b'\x00\x01') == 0


def test_bytes_that_came_off_the_wire_are_recorded_as_they_came(tmp_path):
    labels = wire_pixels(np.arange(60, dtype=np.uint8).reshape(6, 10), 'mono8',
                         make_header(TYPES, 2.0, 'cam'))
    camera = wire_pixels(np.full((6, 10, 3), 90, np.uint8), 'rgb8',
                         make_header(TYPES, 2.0, 'cam'))
    path = tmp_path / 'replay.mcap'
    recorder = McapRecorder(path, 'jpeg', 0)
    wire = encode_image_message(labels)
    recorder.write('/labels', labels, 5, serialized=wire)
    # a colour image becomes a JPEG: the bytes given are not what is recorded
    recorder.write('/camera', camera, 5, serialized=encode_image_message(camera))
    odometry = serialize_message_of_odometry()   # once: rclpy leaves CDR padding unset
    recorder.write_cdr('/odometry', 'nav_msgs/msg/Odometry', odometry, 7)
    assert recorder.close() == path
    with AnyReader([path]) as reader:
        raw = {conn.topic: (conn.msgtype, data, log_ns)
               for conn, log_ns, data in reader.messages()}
    assert raw['/labels'] == ('sensor_msgs/msg/Image', wire, 5)
    assert raw['/camera/compressed'][0] == 'sensor_msgs/msg/CompressedImage'
    assert raw['/odometry'] == ('nav_msgs/msg/Odometry', odometry, 7)


def serialize_message_of_odometry() -> bytes:
    return serialize_message(Odometry(child_frame_id='base_link'))
