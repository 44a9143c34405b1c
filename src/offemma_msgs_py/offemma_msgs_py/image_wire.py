"""Camera-size sensor_msgs/Image on the wire as CDR bytes, without rclpy's message classes.

rclpy copies an Image's `data` between its Python and C forms through its message classes:
about 5 ms each way for a 1920x1200 rgb8 frame (6.9 MB) on a 2-core machine, more while
glibc hands it fresh pages (see offemma_msgs_py.memory), and every frame crosses three
processes. rosbags' CDR code writes the fields and joins the pixels once, and reads them
as a view (about 1.2 and 1.5 ms; bench/bench_image_wire.py). The bytes are the CDR rclpy
itself writes (the tests compare them), so a publisher of these bytes and a raw
subscription that decodes them interoperate with every ordinary subscriber and publisher
of the topic (`ros2 topic echo`, RViz, a camera driver).

- `encode_image(pixels, encoding, header)`: pixels -> bytes for `Publisher.publish`;
- `encode_image_message(msg)`: any Image-shaped object (a bag's message, a WireImage made
  by `wire_pixels` or `wire_bad_frame`);
- `decode_image(raw, types)`: the bytes a `raw=True` subscription hands over -> a
  `WireImage`, whose header is the node's own Header class and whose data is a read-only
  view of the received buffer (no copy).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.serde import SerdeError

from .image import BAD_FRAME_ENCODING, MAX_REASON_BYTES, ImageConversionError, image_layout
from .types import MsgTypes
from .typestore import ROS2_STORE

IMAGE_TYPE = 'sensor_msgs/msg/Image'
_NO_PIXELS = np.zeros(0, dtype=np.uint8)


@dataclass(frozen=True)
class WireImage:
    """A received Image: the fields image_to_numpy and friends read, pixels not copied."""

    header: Any
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: np.ndarray


def _wire_header(header: Any) -> Any:
    types = ROS2_STORE.types
    stamp = header.stamp
    return types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=int(stamp.sec),
                                                   nanosec=int(stamp.nanosec)),
        frame_id=str(header.frame_id))


def wire_pixels(pixels: np.ndarray, encoding: str, header: Any) -> WireImage:
    """An Image of `pixels` (HxW or HxWxC in the layout `encoding` names), not copied
    where they are already contiguous little-endian."""
    contiguous, step = image_layout(pixels, encoding)
    height, width = contiguous.shape[:2]
    return WireImage(header=header, height=height, width=width, encoding=encoding,
                     is_bigendian=0, step=step, data=contiguous.reshape(-1).view(np.uint8))


def wire_bad_frame(header: Any, reason: str) -> WireImage:
    """A bad-frame image (see offemma_msgs_py.image.bad_frame_image)."""
    data = np.frombuffer(reason.encode('utf-8')[:MAX_REASON_BYTES], dtype=np.uint8)
    return WireImage(header=header, height=0, width=0, encoding=BAD_FRAME_ENCODING,
                     is_bigendian=0, step=0, data=data)


def encode_image_message(msg: Any) -> bytes:
    """The CDR of any Image-shaped message (rclpy, rosbags ROS 1 or ROS 2, WireImage).

    rosbags writes every field but the pixels (an Image with no data ends in the data's
    uint32 length, and uint8 data needs no alignment); the real length and the pixels are
    joined to it, so the frame is copied once, into the bytes rclpy publishes."""
    store = ROS2_STORE
    data = memoryview(msg.data).cast('B')
    fields = store.serialize_cdr(store.types[IMAGE_TYPE](
        header=_wire_header(msg.header), height=int(msg.height), width=int(msg.width),
        encoding=str(msg.encoding), is_bigendian=int(msg.is_bigendian), step=int(msg.step),
        data=_NO_PIXELS), IMAGE_TYPE)
    return b''.join((fields[:-4], struct.pack('<I', data.nbytes), data))


def encode_image(pixels: np.ndarray, encoding: str, header: Any) -> bytes:
    """The CDR of an Image holding `pixels`, stamped with `header` (rclpy or rosbags)."""
    return encode_image_message(wire_pixels(pixels, encoding, header))


def encode_bad_frame(header: Any, reason: str) -> bytes:
    """The CDR of a bad-frame image."""
    return encode_image_message(wire_bad_frame(header, reason))


def decode_image(raw: bytes, types: MsgTypes) -> WireImage:
    """An Image from its CDR; ImageConversionError when the bytes are not one."""
    try:   # a memoryview: rosbags slices off the encapsulation header without copying
        message = ROS2_STORE.deserialize_cdr(memoryview(raw), IMAGE_TYPE)
    except (SerdeError, ValueError, IndexError, struct.error) as exc:
        raise ImageConversionError(
            f'{len(raw)} bytes are not a serialised sensor_msgs/Image: '
            f'{type(exc).__name__}: {exc}') from exc
    stamp = message.header.stamp
    header = types.Header(stamp=types.Time(sec=stamp.sec, nanosec=stamp.nanosec),
                          frame_id=message.header.frame_id)
    return WireImage(header=header, height=message.height, width=message.width,
                     encoding=message.encoding, is_bigendian=message.is_bigendian,
                     step=message.step, data=message.data)


__all__ = ['IMAGE_TYPE', 'WireImage', 'decode_image', 'encode_bad_frame', 'encode_image',
           'encode_image_message', 'wire_bad_frame', 'wire_pixels']
