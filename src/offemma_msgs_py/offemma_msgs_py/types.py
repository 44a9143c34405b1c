"""Message classes from either rclpy or a rosbags typestore behind one set of names.

The conversions in this package build messages with keyword arguments for every field, which
both rclpy classes and rosbags dataclasses accept. Nodes pass `rclpy_types()`, the replay
tool passes `typestore_types(typestore)` when it writes messages into a bag.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

_NAMES = {
    'Time': 'builtin_interfaces/msg/Time',
    'Header': 'std_msgs/msg/Header',
    'String': 'std_msgs/msg/String',
    'ColorRGBA': 'std_msgs/msg/ColorRGBA',
    'Point': 'geometry_msgs/msg/Point',
    'Quaternion': 'geometry_msgs/msg/Quaternion',
    'Pose': 'geometry_msgs/msg/Pose',
    'PoseStamped': 'geometry_msgs/msg/PoseStamped',
    'Vector3': 'geometry_msgs/msg/Vector3',
    'Path': 'nav_msgs/msg/Path',
    'Odometry': 'nav_msgs/msg/Odometry',
    'Image': 'sensor_msgs/msg/Image',
    'CompressedImage': 'sensor_msgs/msg/CompressedImage',
    'CameraInfo': 'sensor_msgs/msg/CameraInfo',
    'Marker': 'visualization_msgs/msg/Marker',
    'MarkerArray': 'visualization_msgs/msg/MarkerArray',
    'Clock': 'rosgraph_msgs/msg/Clock',
}


@dataclass(frozen=True)
class MsgTypes:
    """The message classes the conversions need, by short name."""

    Time: Any
    Header: Any
    String: Any
    ColorRGBA: Any
    Point: Any
    Quaternion: Any
    Pose: Any
    PoseStamped: Any
    Vector3: Any
    Path: Any
    Odometry: Any
    Image: Any
    CompressedImage: Any
    CameraInfo: Any
    Marker: Any
    MarkerArray: Any
    Clock: Any
    from_typestore: bool = False


@lru_cache(maxsize=1)
def rclpy_types() -> MsgTypes:
    """The rclpy (generated Python) message classes."""
    classes = {}
    for short, full in _NAMES.items():
        pkg, _, name = full.split('/')
        classes[short] = getattr(importlib.import_module(f'{pkg}.msg'), name)
    return MsgTypes(**classes)


def typestore_types(typestore: Any) -> MsgTypes:
    """The dataclasses of a rosbags typestore (ROS 2 or ROS 1 flavoured)."""
    classes = {short: typestore.types[full] for short, full in _NAMES.items()}
    return MsgTypes(**classes, from_typestore=True)


def byte_field(types: MsgTypes, data: bytes | memoryview) -> Any:
    """A uint8[] field value the target library accepts (numpy for rosbags, bytes for rclpy)."""
    if types.from_typestore:
        return np.frombuffer(data, dtype=np.uint8)
    return bytes(data)
