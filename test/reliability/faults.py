"""Fault injection for bags: a copy of a generated bag with chosen camera frames broken.

The copy is written by rosbags as the original was (the same connections, log times and
other messages); only the frames named are replaced, each by what a broken camera driver or
a damaged file would hold.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

CAMERA = '/pylon_camera_node/image_raw'


def garbage_jpeg(msg: Any) -> Any:
    """A CompressedImage whose bytes start like a JPEG and then are noise."""
    msg.data = np.frombuffer(b'\xff\xd8\xff\xe0' + bytes(range(256)) * 4, dtype=np.uint8)
    return msg


def empty_jpeg(msg: Any) -> Any:
    """A CompressedImage with no bytes at all."""
    msg.data = np.zeros(0, dtype=np.uint8)
    return msg


def zero_size(msg: Any) -> Any:
    """A raw Image of 0x0 pixels and no data."""
    msg.width = msg.height = msg.step = 0
    msg.data = np.zeros(0, dtype=np.uint8)
    return msg


def short_data(msg: Any) -> Any:
    """A raw Image whose data ends half way through (fewer than height x step bytes)."""
    msg.data = np.ascontiguousarray(msg.data[: len(msg.data) // 2])
    return msg


def break_frames(source: Path, destination: Path,
                 faults: dict[int, Callable[[Any], Any]]) -> Path:
    """Copy a ROS 2 bag, the camera frame with ordinal k (0-based, in log order) replaced by
    faults[k](frame)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    ordinal = 0
    with AnyReader([source], default_typestore=store) as reader, \
            Writer(destination, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        out = {conn.id: writer.add_connection(conn.topic, conn.msgtype, typestore=store)
               for conn in reader.connections}
        for conn, log_ns, raw in reader.messages():
            data = raw
            if conn.topic == CAMERA:
                fault = faults.get(ordinal)
                ordinal += 1
                if fault is not None:
                    msg = fault(reader.deserialize(raw, conn.msgtype))
                    data = store.serialize_cdr(msg, conn.msgtype)
            writer.write(out[conn.id], log_ns, data)
    return destination
