"""Bag messages (rosbags, ROS 1 or ROS 2) in the form the replay sends them, and the
graph's outputs read back: the camera frame as a WireImage, camera_info as rclpy CameraInfo,
odometry as ROS 2 CDR bytes, a MarkerArray's stamp (or a message's header stamp) from its CDR,
a sent frame's pixels."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile
from sensor_msgs.msg import CameraInfo, RegionOfInterest

from offemma_msgs_py import compressed_to_rgb, image_to_rgb, rclpy_types, stamp_to_ns
from offemma_msgs_py.image import ImageConversionError
from offemma_msgs_py.image_wire import WireImage, wire_bad_frame, wire_pixels
from offemma_msgs_py.qos import MAP_QOS
from offemma_msgs_py.typestore import ROS2_STORE as _ROS2
from offemma_planner.evaluation.bags import ODOMETRY_TYPE, BagIndex, camera_info_field


def _header_at(msg: Any, stamp_ns: int | None) -> Any:
    """An rclpy Header like msg's, stamped exactly stamp_ns (default: msg's own stamp)."""
    types = rclpy_types()
    ns = stamp_to_ns(msg.header.stamp) if stamp_ns is None else int(stamp_ns)
    sec, nanosec = divmod(ns, 1_000_000_000)
    return types.Header(stamp=types.Time(sec=sec, nanosec=nanosec),
                        frame_id=str(msg.header.frame_id))


def wire_image(msg: Any, compressed: bool, stamp_ns: int | None = None) -> WireImage:
    """The camera frame as the Image the replay sends (a CompressedImage is decoded to
    rgb8), stamped stamp_ns (the stamp the replay indexed it by) or its own header stamp;
    its pixels stay in the bag reader's buffer until image_wire serialises them.

    A CompressedImage that does not decode becomes a bad-frame image saying why, so that the
    graph answers it (bad_image) like any other bad frame and the replay goes on."""
    header = _header_at(msg, stamp_ns)
    if compressed:
        try:
            return wire_pixels(compressed_to_rgb(msg), 'rgb8', header)
        except ImageConversionError as exc:
            return wire_bad_frame(header, f'offemma-replay: {exc}')
    return WireImage(header=header, height=int(msg.height), width=int(msg.width),
                     encoding=str(msg.encoding), is_bigendian=int(msg.is_bigendian),
                     step=int(msg.step),
                     data=np.frombuffer(memoryview(msg.data).cast('B'), dtype=np.uint8))


def frame_rgb(image: Any) -> np.ndarray | None:
    """A sent frame's pixels, to draw the plan into; None for a frame that has none."""
    try:
        return image_to_rgb(image)
    except ImageConversionError:
        return None


def rclpy_camera_info(msg: Any, stamp_ns: int) -> Any:
    """A camera_info (ROS 1 or ROS 2 field names) as rclpy CameraInfo stamped like the frame."""
    def field_of(name: str) -> list[float]:
        return [float(v) for v in camera_info_field(msg, name)]

    roi = msg.roi
    return CameraInfo(
        header=_header_at(msg, stamp_ns),
        height=int(msg.height), width=int(msg.width),
        distortion_model=str(msg.distortion_model),
        d=field_of('d'), k=field_of('k'), r=field_of('r'), p=field_of('p'),
        binning_x=int(msg.binning_x), binning_y=int(msg.binning_y),
        roi=RegionOfInterest(x_offset=int(roi.x_offset), y_offset=int(roi.y_offset),
                             height=int(roi.height), width=int(roi.width),
                             do_rectify=bool(roi.do_rectify)))


MARKER_ARRAY_TYPE = 'visualization_msgs/msg/MarkerArray'
GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
#: The guard's grid as planner_node sends it (MAP_QOS: RELIABLE, TRANSIENT_LOCAL, depth 1),
#: read VOLATILE (it matches), so a graph that outlives a replay does not hand the next one
#: the last grid of the run before, and 10 deep, so that none is overwritten before the
#: replay's executor has taken it.
GRID_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=MAP_QOS.reliability, durability=DurabilityPolicy.VOLATILE)


def odometry_cdr(msg: Any, stamp_ns: int | None = None) -> bytes:
    """A bag's odometry (rosbags, ROS 1 or ROS 2) as the CDR of a ROS 2 nav_msgs/Odometry,
    stamped stamp_ns or its own stamp: the bytes rclpy writes for the same message (a test
    compares them), built in about a fifth of the time of an rclpy message and its
    serialisation, and published and recorded as they are (50 Hz odometry: ~12 a frame)."""
    t = _ROS2.types
    ns = stamp_to_ns(msg.header.stamp) if stamp_ns is None else int(stamp_ns)
    sec, nanosec = divmod(ns, 1_000_000_000)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    vector = t['geometry_msgs/msg/Vector3']
    odometry = t[ODOMETRY_TYPE](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec),
            frame_id=str(msg.header.frame_id)),
        child_frame_id=str(msg.child_frame_id),
        pose=t['geometry_msgs/msg/PoseWithCovariance'](
            pose=t['geometry_msgs/msg/Pose'](
                position=t['geometry_msgs/msg/Point'](x=float(p.x), y=float(p.y),
                                                      z=float(p.z)),
                orientation=t['geometry_msgs/msg/Quaternion'](x=float(q.x), y=float(q.y),
                                                              z=float(q.z), w=float(q.w))),
            covariance=np.asarray(msg.pose.covariance, dtype=np.float64)),
        twist=t['geometry_msgs/msg/TwistWithCovariance'](
            twist=t['geometry_msgs/msg/Twist'](
                linear=vector(x=float(lin.x), y=float(lin.y), z=float(lin.z)),
                angular=vector(x=float(ang.x), y=float(ang.y), z=float(ang.z))),
            covariance=np.asarray(msg.twist.covariance, dtype=np.float64)))
    return bytes(_ROS2.serialize_cdr(odometry, ODOMETRY_TYPE))


def warm_up(index: BagIndex) -> None:
    """Serialise the bag's first odometry sample once and drop it: rosbags builds its
    Odometry writer on the first call (about 60 ms here), which is then spent while the
    graph starts instead of before the first frame."""
    if index.odometry_msgs:
        odometry_cdr(index.odometry_msgs[0])


def first_marker_stamp_ns(raw: bytes) -> int:
    """The header stamp (ns) of a serialised MarkerArray's first marker, read from its CDR
    (encapsulation, the marker count, then the first marker's stamp); 0 when it has none."""
    if len(raw) < 16 or raw[1] not in (0, 1):
        return 0
    order = '<' if raw[1] else '>'
    count, sec, nanosec = struct.unpack_from(order + 'IiI', raw, 4)
    return sec * 1_000_000_000 + nanosec if count else 0


def header_stamp_ns(raw: bytes) -> int:
    """The header stamp (ns) of a serialised message whose first field is a std_msgs/Header
    (an OccupancyGrid), read from its CDR after the encapsulation; 0 when it is too short."""
    if len(raw) < 12 or raw[1] not in (0, 1):
        return 0
    sec, nanosec = struct.unpack_from(('<' if raw[1] else '>') + 'iI', raw, 4)
    return sec * 1_000_000_000 + nanosec
