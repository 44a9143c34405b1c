"""sensor_msgs/Image and CompressedImage <-> numpy, without cv_bridge.

Works on rclpy messages and rosbags dataclasses alike: only the field values are read.
Every malformed input raises ImageConversionError with a message that says what is wrong,
so a node can log it and go on with the next frame.

A node that cannot use a frame passes on a bad-frame image in its place (bad_frame_image:
0x0 pixels, the frame's header, the reason as its data), so that the next node answers that
frame at once (as a failure, with the reason) instead of never: converting one raises
ImageConversionError carrying the upstream reason.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .types import MsgTypes, byte_field


class ImageConversionError(ValueError):
    """An image message that cannot be turned into pixels."""


# encoding -> (numpy dtype, channels)
_ENCODINGS: dict[str, tuple[str, int]] = {
    'rgb8': ('u1', 3), 'bgr8': ('u1', 3), 'rgba8': ('u1', 4), 'bgra8': ('u1', 4),
    'mono8': ('u1', 1), '8UC1': ('u1', 1), '8UC3': ('u1', 3), '8UC4': ('u1', 4),
    'mono16': ('u2', 1), '16UC1': ('u2', 1), 'rgb16': ('u2', 3), 'bgr16': ('u2', 3),
    '32FC1': ('f4', 1),
    'bayer_rggb8': ('u1', 1), 'bayer_bggr8': ('u1', 1),
    'bayer_gbrg8': ('u1', 1), 'bayer_grbg8': ('u1', 1),
    'bayer_rggb16': ('u2', 1), 'bayer_bggr16': ('u2', 1),
    'bayer_gbrg16': ('u2', 1), 'bayer_grbg16': ('u2', 1),
}

# OpenCV names a Bayer pattern by the 2x2 block starting at the second row and column, so
# ROS's rggb (R at the origin) is OpenCV's BG. Same mapping as cv_bridge.
_BAYER_TO_RGB = {
    'rggb': cv2.COLOR_BayerBG2RGB,
    'bggr': cv2.COLOR_BayerRG2RGB,
    'gbrg': cv2.COLOR_BayerGR2RGB,
    'grbg': cv2.COLOR_BayerGB2RGB,
}

SUPPORTED_ENCODINGS = tuple(_ENCODINGS)

#: The encoding of a bad-frame image (no pixels; its data is the reason, UTF-8).
BAD_FRAME_ENCODING = 'offemma/bad_frame'
MAX_REASON_BYTES = 1000


def bad_frame_image(types: MsgTypes, header: Any, reason: str) -> Any:
    """An Image that stands for a frame that could not be used, stamped like it."""
    data = reason.encode('utf-8')[:MAX_REASON_BYTES]
    return types.Image(header=header, height=0, width=0, encoding=BAD_FRAME_ENCODING,
                       is_bigendian=0, step=0, data=byte_field(types, data))


def bad_frame_reason(msg: Any) -> str | None:
    """Why the frame was bad, for a bad-frame image; None for any other image."""
    if str(getattr(msg, 'encoding', '')) != BAD_FRAME_ENCODING:
        return None
    raw = bytes(memoryview(msg.data).cast('B'))
    return raw.decode('utf-8', 'replace') or 'bad frame (no reason given)'


def image_to_numpy(msg: Any) -> np.ndarray:
    """The pixels of an Image as stored: HxW or HxWxC, native byte order, no colour change.

    Honours `step` (row padding) and `is_bigendian`. The result is a fresh array, never a
    view into the message buffer.
    """
    encoding = str(msg.encoding)
    upstream = bad_frame_reason(msg)
    if upstream is not None:
        raise ImageConversionError(upstream)
    if encoding not in _ENCODINGS:
        raise ImageConversionError(
            f'unsupported image encoding {encoding!r} '
            f'(supported: {", ".join(SUPPORTED_ENCODINGS)})')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ImageConversionError(f'image has zero size ({width}x{height})')
    kind, channels = _ENCODINGS[encoding]
    dtype = np.dtype(kind).newbyteorder('>' if msg.is_bigendian else '<')
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise ImageConversionError(
            f'step {step} is shorter than a row of {width} {encoding} pixels ({row_bytes} bytes)')
    buffer = np.frombuffer(memoryview(msg.data).cast('B'), dtype=np.uint8)
    if buffer.size < step * (height - 1) + row_bytes:
        raise ImageConversionError(
            f'truncated image data: {buffer.size} bytes for {width}x{height} {encoding} '
            f'with step {step} (need {step * (height - 1) + row_bytes})')
    rows = np.lib.stride_tricks.as_strided(buffer, shape=(height, row_bytes), strides=(step, 1))
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(
        (height, width, channels) if channels > 1 else (height, width))
    return pixels.astype(dtype.newbyteorder('='), copy=False)


def image_to_rgb(msg: Any) -> np.ndarray:
    """An Image as HxWx3 uint8 RGB, whatever its encoding (bayer demosaiced, 16 bit scaled)."""
    pixels = image_to_numpy(msg)
    encoding = str(msg.encoding)
    if pixels.dtype == np.uint16:
        pixels = (pixels >> 8).astype(np.uint8)
    elif pixels.dtype != np.uint8:
        finite = np.nan_to_num(pixels.astype(np.float32))
        span = float(finite.max() - finite.min()) or 1.0
        pixels = ((finite - finite.min()) * (255.0 / span)).astype(np.uint8)
    if encoding.startswith('bayer_'):
        return cv2.cvtColor(pixels, _BAYER_TO_RGB[encoding[6:10]])
    if pixels.ndim == 2:
        return cv2.cvtColor(pixels, cv2.COLOR_GRAY2RGB)
    if encoding.startswith('bgra'):
        return cv2.cvtColor(pixels, cv2.COLOR_BGRA2RGB)
    if encoding.startswith('bgr'):
        return cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB)
    if pixels.shape[2] == 4:
        return np.ascontiguousarray(pixels[:, :, :3])
    return pixels


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """A CompressedImage (jpeg or png, as `format` says or the bytes show) as HxWx3 RGB."""
    data = np.frombuffer(memoryview(msg.data).cast('B'), dtype=np.uint8)
    if data.size == 0:
        raise ImageConversionError('compressed image has no data')
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if decoded is None:
        raise ImageConversionError(
            f'compressed image ({msg.format or "no format"}, {data.size} bytes) does not decode')
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


def numpy_to_image(types: MsgTypes, pixels: np.ndarray, encoding: str, header: Any) -> Any:
    """An Image message holding `pixels` (HxW or HxWxC, in the layout `encoding` names)."""
    contiguous, step = image_layout(pixels, encoding)
    height, width = contiguous.shape[:2]
    return types.Image(
        header=header, height=height, width=width, encoding=encoding, is_bigendian=0,
        step=step, data=byte_field(types, contiguous.tobytes()))


def image_layout(pixels: np.ndarray, encoding: str) -> tuple[np.ndarray, int]:
    """`pixels` as the contiguous little-endian array an Image of `encoding` holds, and its
    row step in bytes; ImageConversionError when the shape does not fit the encoding."""
    if encoding not in _ENCODINGS:
        raise ImageConversionError(f'unsupported image encoding {encoding!r}')
    kind, channels = _ENCODINGS[encoding]
    expected = (channels,) if channels > 1 else ()
    if pixels.ndim != 2 + bool(expected) or pixels.shape[2:] != expected:
        raise ImageConversionError(
            f'array of shape {pixels.shape} does not fit encoding {encoding!r}')
    contiguous = np.ascontiguousarray(pixels, dtype=np.dtype(kind).newbyteorder('<'))
    return contiguous, contiguous.shape[1] * channels * contiguous.dtype.itemsize


def rgb_to_compressed(types: MsgTypes, rgb: np.ndarray, header: Any, fmt: str = 'jpeg',
                      quality: int = 90) -> Any:
    """A CompressedImage (jpeg or png) of an RGB array."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == 'jpeg' else []
    ok, encoded = cv2.imencode('.jpg' if fmt == 'jpeg' else '.png', bgr, params)
    if not ok:
        raise ImageConversionError(f'could not encode a {rgb.shape} image as {fmt}')
    return types.CompressedImage(header=header, format=fmt,
                                 data=byte_field(types, encoded.tobytes()))


def use_opencv_threads(count: int) -> int:
    """Give OpenCV `count` worker threads in this process (0: its default, one per core);
    returns how many it now uses. A node that already runs beside others gains little from
    OpenCV splitting each call, and its idle workers spin on the cores the others need."""
    if count < 0:
        raise ValueError(f'OpenCV threads must be >= 0 (0: one per core), got {count}')
    cv2.setNumThreads(count if count > 0 else -1)
    return int(cv2.getNumThreads())
