"""replay.mcap: every input the replay published and every output of the graph, for Foxglove.

Messages are recorded as CDR: the bytes a raw subscription took (the chains, the labels and
any image kept unconverted), the bytes the replay published (odometry, images), or rclpy's
serialisation of the others; into a rosbags rosbag2 writer with the
mcap storage and the ROS 2 Jazzy typestore's schemas, then the .mcap file is moved out of the
rosbag2 directory to <out>/replay.mcap (Foxglove and `ros2 bag play` open it). Colour images
can be kept raw, stored as JPEG CompressedImage on `<topic>/compressed` (default: a 1920x1200
rgb8 frame is 6.9 MB), or left out; single-channel label images stay raw, their ids exact,
and so do frames that cannot be converted (a broken camera frame is recorded as it came).
A JPEG is at most `jpeg_width` pixels wide (aspect kept; 0: as wide as the image): encoding
the camera frame and the overlay at 1920x1200 was about a quarter of the replay's CPU per
frame, and a view in Foxglove needs no more; `raw` keeps every pixel.
Log times are the messages' own (sim) stamps, so inputs and the outputs computed from them
line up. The guard's traversability grid (nav_msgs/OccupancyGrid) is recorded as it came,
at its header stamp: that of the frame that updated it.

The rosbag2 directory is a hidden `.replay-mcap.<pid>.*` beside the destination. One left by
a replay that was killed (its process is gone) is cleared when the next recorder starts in
that directory: the .mcap it held (complete chunks up to the kill; `mcap recover` reads it)
is kept as `<name>.unfinished-<pid>.mcap`, and the directory removed.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any

import cv2
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from offemma_msgs_py import image_to_rgb, rclpy_types, rgb_to_compressed
from offemma_msgs_py.image import BAD_FRAME_ENCODING, ImageConversionError
from offemma_msgs_py.image_wire import IMAGE_TYPE, WireImage, encode_image_message
from offemma_msgs_py.typestore import ROS2_STORE

IMAGE_MODES = ('jpeg', 'raw', 'none')
# single-channel images (segmentation label ids) are never JPEG-compressed, nor bad-frame
# images (no pixels; their data is the reason)
SINGLE_CHANNEL = ('mono8', '8UC1', 'mono16', '16UC1')
KEEP_RAW = (*SINGLE_CHANNEL, BAD_FRAME_ENCODING)
WORKDIR_PREFIX = '.replay-mcap.'


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:   # someone else's process: alive
        return True
    return True


def clear_stale_workdirs(destination: Path) -> list[Path]:
    """Remove the rosbag2 directories that dead replays left beside `destination`, keeping
    each one's .mcap as `<stem>.unfinished-<pid>.mcap`; returns the files kept."""
    kept: list[Path] = []
    parent, stem = Path(destination).parent, Path(destination).stem
    if not parent.is_dir():
        return kept
    for workdir in sorted(parent.glob(WORKDIR_PREFIX + '*')):
        owner = workdir.name[len(WORKDIR_PREFIX):].split('.', 1)[0]
        if not workdir.is_dir() or (owner.isdigit() and _alive(int(owner))):
            continue
        owner = owner if owner.isdigit() else 'unknown'
        for produced in sorted(workdir.glob('*/*.mcap')):
            if produced.stat().st_size == 0:
                continue
            target, n = parent / f'{stem}.unfinished-{owner}.mcap', 1
            while target.exists():
                n += 1
                target = parent / f'{stem}.unfinished-{owner}-{n}.mcap'
            shutil.move(str(produced), target)
            kept.append(target)
        shutil.rmtree(workdir, ignore_errors=True)
    return kept


def msgtype_of(msg: Any) -> str:
    """'sensor_msgs/msg/Image' of an rclpy message instance (or of a WireImage)."""
    if isinstance(msg, WireImage):
        return IMAGE_TYPE
    module = type(msg).__module__.split('.')
    return f'{module[0]}/msg/{type(msg).__name__}'


class McapRecorder:
    """Thread-safe recorder; write() from any callback, close() once at the end."""

    def __init__(self, path: Path, image_mode: str = 'jpeg', jpeg_width: int = 0) -> None:
        if image_mode not in IMAGE_MODES:
            raise ValueError(f'image mode {image_mode!r} (one of {", ".join(IMAGE_MODES)})')
        self.path = Path(path)
        self.image_mode = image_mode
        if jpeg_width < 0:
            raise ValueError(f'JPEG width {jpeg_width} must be >= 0 (0: full width)')
        self.jpeg_width = jpeg_width
        self._typestore = ROS2_STORE
        self.salvaged = clear_stale_workdirs(self.path)
        self._workdir = Path(tempfile.mkdtemp(prefix=f'{WORKDIR_PREFIX}{os.getpid()}.',
                                              dir=self.path.parent))
        self._bagdir = self._workdir / self.path.stem
        self._writer = Writer(self._bagdir, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections: dict[tuple[str, str], Any] = {}
        self._lock = threading.Lock()
        self._closed = False
        self.counts: dict[str, int] = {}

    def write(self, topic: str, msg: Any, log_ns: int, serialized: bytes | None = None
              ) -> None:
        """Record an rclpy message or a WireImage; colour images follow image_mode.
        `serialized`: the message's CDR as it came off the wire, recorded as is when the
        message is kept unconverted (instead of serialising it again)."""
        msgtype = msgtype_of(msg)
        if msgtype == 'sensor_msgs/msg/Image' and self.image_mode != 'raw':
            if self.image_mode == 'none':
                return
            if str(msg.encoding) not in KEEP_RAW:   # label ids must stay exact
                try:
                    msg = _to_jpeg(msg, self.jpeg_width)
                except ImageConversionError:
                    pass   # a broken frame is recorded as it came: that is the evidence
                else:
                    topic = topic.rstrip('/') + '/compressed'
                    msgtype = 'sensor_msgs/msg/CompressedImage'
                    serialized = None
        if serialized is None:
            serialized = _serialize(msg)
        self.write_cdr(topic, msgtype, serialized, log_ns)

    def write_cdr(self, topic: str, msgtype: str, data: bytes | memoryview, log_ns: int
                  ) -> None:
        """Record a message already serialised (CDR), e.g. bytes a raw subscription took."""
        with self._lock:
            if self._closed:
                return
            key = (topic, msgtype)
            conn = self._connections.get(key)
            if conn is None:
                conn = self._writer.add_connection(topic, msgtype, typestore=self._typestore)
                self._connections[key] = conn
            self._writer.write(conn, max(int(log_ns), 0), data)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> Path | None:
        """Finish the file and move it to `path`; None when nothing was recorded."""
        with self._lock:
            if self._closed:
                return None
            self._closed = True
            self._writer.close()
        try:
            produced = self._bagdir / f'{self._bagdir.name}.mcap'
            if not self.counts or not produced.exists():
                return None
            shutil.move(str(produced), self.path)
            return self.path
        finally:
            shutil.rmtree(self._workdir, ignore_errors=True)


def _serialize(msg: Any) -> bytes:
    return encode_image_message(msg) if isinstance(msg, WireImage) else \
        serialize_message(msg)


def _to_jpeg(msg: Any, width: int) -> Any:
    rgb = image_to_rgb(msg)
    if 0 < width < rgb.shape[1]:
        height = max(1, round(rgb.shape[0] * width / rgb.shape[1]))
        rgb = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
    return rgb_to_compressed(rclpy_types(), rgb, msg.header, fmt='jpeg', quality=85)
