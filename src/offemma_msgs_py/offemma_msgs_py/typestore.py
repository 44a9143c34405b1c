"""One rosbags typestore of ROS 2 Jazzy's messages per process, for everything that reads or
writes CDR without rclpy (image_wire, odometry bytes, replay.mcap).

Building a typestore takes about half a second, and each one compiles its serialisers for
every message type again on first use: one shared store pays both once. It is built at
import, so that a node's first frame does not wait for it.
"""

from __future__ import annotations

from typing import Any

from rosbags.typesys import Stores, get_typestore

ROS2_STORE: Any = get_typestore(Stores.ROS2_JAZZY)

__all__ = ['ROS2_STORE']
