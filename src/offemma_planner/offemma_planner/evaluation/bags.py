"""Reading RELLIS-3D bags (ROS1 .bag as distributed) and ROS 2 bags (mcap, sqlite3).

rosbags reads them all without a conversion step. A replay first indexes every bag on its own
(so that an error can name the file), reading the whole file once: odometry is kept in memory
(it is small and the lockstep runner publishes it ahead of each frame), camera frames are
indexed by their header stamps read from the serialised bytes, without decoding the pixels
(in a ROS1 bag, whose chunks are compressed whole, a chunk is decompressed only as far as
the messages read from it: a frame's stamp is in its first bytes and a frame usually ends
its chunk, so the index pass costs a fraction of reading the frames).
Every problem (no such file, not a bag, truncated, a topic missing, empty or of the wrong
type) is a BagError with one line that names the file and the topic, raised before the
replay creates any output.

Odometry is sorted by stamp for interpolation. Where its stamps jump back (a clock reset
inside a bag, or parts that overlap in time, such as the same bag given twice), sorting would
interleave two timelines into a ground truth the vehicle never drove: each jump is kept in
the index (OdometryJump, with a warning line) and the span of stamps it mixes is marked on
the track, so that no frame is scored across it.
"""

from __future__ import annotations

import bz2
import heapq
import struct
from collections.abc import Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, cast

import lz4.frame
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1.reader import Header as Ros1Header
from rosbags.rosbag1.reader import RecordType as Ros1RecordType

from offemma_msgs_py import odometry_to_ego_state, stamp_to_ns
from offemma_msgs_py import topics as topic_names
from offemma_planner.evaluation.scoring import OdometryTrack

IMAGE_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
ODOMETRY_TYPE = 'nav_msgs/msg/Odometry'


class BagError(Exception):
    """A bag that cannot be replayed; str() is one line naming the file and the topic."""


@dataclass(frozen=True)
class TopicSelection:
    """Which bag topics are the camera, its camera_info and the odometry (RELLIS defaults)."""

    camera: str = topic_names.CAMERA_IMAGE
    camera_info: str = topic_names.CAMERA_INFO
    odometry: str = topic_names.ODOMETRY


@dataclass(frozen=True)
class FrameRef:
    """One camera message: its ordinal in the merged bags, image stamp and bag log time."""

    index: int
    stamp_ns: int
    log_ns: int

    @property
    def stamp(self) -> float:
        return self.stamp_ns * 1e-9


@dataclass(frozen=True)
class OdometryJump:
    """Odometry whose stamps went back: after a sample stamped newest_s came one stamped to_s.

    Every stamp in [to_s, newest_s] may then belong to either timeline.
    """

    path: str
    to_s: float
    newest_s: float

    @property
    def back_s(self) -> float:
        return self.newest_s - self.to_s

    def describe(self) -> dict[str, Any]:
        return {'path': self.path, 'to_s': self.to_s, 'newest_s': self.newest_s,
                'back_s': self.back_s}


@dataclass
class BagIndex:
    """What a replay needs to know about its bags before it starts."""

    paths: list[Path]
    topics: TopicSelection
    camera_type: str
    frames: list[FrameRef]
    odometry_msgs: list[Any]
    odometry: OdometryTrack
    odometry_stamps_ns: list[int]
    camera_info: Any
    ros1: bool
    per_file: dict[str, dict[str, int]] = field(default_factory=dict)
    odometry_jumps: list[OdometryJump] = field(default_factory=list)

    @property
    def compressed(self) -> bool:
        return self.camera_type.endswith('CompressedImage')

    def describe(self) -> dict[str, Any]:
        return {'paths': [str(p) for p in self.paths], 'topics': vars(self.topics).copy(),
                'camera_type': self.camera_type, 'frames': len(self.frames),
                'odometry': len(self.odometry_msgs), 'format': 'ros1' if self.ros1 else 'ros2',
                'per_file': self.per_file,
                'odometry_span_s': [float(self.odometry.t[0]), float(self.odometry.t[-1])],
                'odometry_jumps': [j.describe() for j in self.odometry_jumps]}

    def warnings(self) -> list[str]:
        """One line per odometry jump: where, how far back, which frames are not scored."""
        return [f'{jump.path}: topic {self.topics.odometry}: stamps jump back '
                f'{jump.back_s:.3f} s (from {jump.newest_s:.3f} to {jump.to_s:.3f}); no frame '
                f'is scored whose ground truth reaches into [{jump.to_s:.3f}, '
                f'{jump.newest_s:.3f}] (counted as frames without ground truth)'
                for jump in self.odometry_jumps]


def camera_info_field(msg: Any, name: str) -> Any:
    """A CameraInfo matrix field by its ROS 2 name (d, k, r, p), ROS 1 bags naming it D, K..."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def _names(paths: Sequence[Path]) -> str:
    return ', '.join(str(p) for p in paths)


def _header_stamp_ns(raw: bytes | memoryview, ros1: bool) -> int:
    """The header stamp of a serialised Image/CompressedImage, from its first bytes.

    ROS1: uint32 seq, uint32 sec, uint32 nsec. CDR: 4-byte encapsulation header (byte 1 says
    the endianness), then int32 sec, uint32 nanosec.
    """
    data = bytes(raw[:12])
    if ros1:
        sec, nsec = struct.unpack_from('<II', data, 4)
    else:
        order = '<' if data[1] & 1 else '>'
        sec, nsec = struct.unpack_from(order + 'iI', data, 4)
    return int(sec) * 1_000_000_000 + int(nsec)


# -- the index pass over a ROS1 bag, decompressing each chunk only as far as it is read ------

_STAMP_BYTES = 12  # a serialised Image/CompressedImage's first bytes up to its header stamp
_U32 = struct.Struct('<I')


class _Chunk:
    """A ROS1 chunk, decompressed whole or only as far as it has been read.

    A camera frame is usually the last message of its chunk (a recorder closes a chunk once
    it passes its size threshold, and one 1920x1200 frame does), so the index pass, which
    needs only the first bytes of each frame, skips decompressing almost all of its pixels.
    Read whole (the frame pass), a chunk hands out views of its buffer instead of copies.
    """

    def __init__(self, bio: BinaryIO, datapos: int, datasize: int, compression: str,
                 whole: bool) -> None:
        if compression not in ('bz2', 'lz4', 'none'):
            raise BagError(f'chunk compression {compression!r} is not supported')
        self._bio, self._datapos, self._whole = bio, datapos, whole
        self._plain = compression == 'none'
        self._input = b''
        self._buffer: bytes | bytearray = bytearray()
        self._decompressor: Any = None
        if self._plain and not whole:
            return   # read from the file piece by piece
        bio.seek(datapos)
        data = bio.read(datasize)
        if self._plain:
            self._buffer = data
        elif whole:
            self._buffer = bz2.decompress(data) if compression == 'bz2' \
                else lz4.frame.decompress(data)
        else:
            self._input = data
            self._decompressor = bz2.BZ2Decompressor() if compression == 'bz2' \
                else lz4.frame.LZ4FrameDecompressor()

    def read(self, pos: int, size: int) -> bytes | memoryview:
        """size bytes from pos (uncompressed), decompressing what is still missing: a view
        of a chunk read whole, else a copy (so that no message keeps a chunk alive)."""
        end = pos + size
        if self._plain and not self._whole:
            self._bio.seek(self._datapos + pos)
            piece = self._bio.read(size)
            if len(piece) < size:
                raise BagError('chunk ends inside a message')
            return piece
        while len(self._buffer) < end and self._decompressor is not None:
            piece = self._decompressor.decompress(self._input, max(end - len(self._buffer),
                                                                   1 << 16))
            self._input = b''
            if not piece:
                break
            self._buffer += piece
        if len(self._buffer) < end:
            raise BagError('chunk ends inside a message')
        if self._whole:
            return memoryview(self._buffer)[pos:end]
        return bytes(self._buffer[pos:end])


def _record_header(chunk: _Chunk, pos: int) -> tuple[dict[str, bytes], int]:
    """The fields of the record at pos and where its data length field is."""
    (size,) = _U32.unpack(chunk.read(pos, 4))
    raw = bytes(chunk.read(pos + 4, size))
    fields: dict[str, bytes] = {}
    at = 0
    while at < size:
        (length,) = _U32.unpack_from(raw, at)
        name, _, value = raw[at + 4:at + 4 + length].partition(b'=')
        fields[name.decode()] = value
        at += 4 + length
    return fields, pos + 4 + size


def _ros1_messages(reader: Ros1Reader, connections: Sequence[Any], *,
                   stamp_only: Collection[int] = (), times: Collection[int] | None = None,
                   whole: bool = False) -> Iterator[tuple[Any, int, bytes | memoryview]]:
    """(connection, log time, raw) in log-time order like Reader.messages, reading only what
    is asked for: messages logged at `times` (all when None; the others are skipped without
    decompressing their chunks), of the connections in stamp_only only the first
    _STAMP_BYTES bytes, each chunk decompressed only as far as it is read unless `whole`."""
    assert reader.bio is not None
    bio = reader.bio
    by_id = {c.id: c for c in connections}
    current: tuple[int, _Chunk] | None = None
    for entry in heapq.merge(*(reader.indexes[c.id] for c in connections)):
        if times is not None and entry.time not in times:
            continue
        if current is None or current[0] != entry.chunk_pos:
            current = None   # the previous chunk's buffer goes before the next is read
            bio.seek(entry.chunk_pos)
            compression = Ros1Header.read(bio, Ros1RecordType.CHUNK).get_string('compression')
            chunk = reader.chunks[entry.chunk_pos]
            current = (entry.chunk_pos, _Chunk(bio, chunk.datapos, chunk.datasize, compression,
                                               whole))
        data = current[1]
        pos = entry.offset
        while True:   # connection records may come before a message in its chunk
            fields, length_at = _record_header(data, pos)
            (length,) = _U32.unpack(data.read(length_at, 4))
            if fields.get('op') != bytes([Ros1RecordType.CONNECTION]):
                break
            pos = length_at + 4 + length
        if fields.get('op') != bytes([Ros1RecordType.MSGDATA]):
            raise BagError('expected message data')
        conn = by_id[_U32.unpack(fields['conn'])[0]]
        size = min(length, _STAMP_BYTES) if conn.id in stamp_only else length
        yield conn, entry.time, data.read(length_at + 4, size)


def _open_error(path: Path, exc: Exception) -> BagError:
    text = str(exc).strip() or type(exc).__name__
    return BagError(f'{path}: not a readable bag ({text})')


def index_bags(paths: Sequence[str | Path], topics: TopicSelection | None = None) -> BagIndex:
    """Validate and index the bags (one bag, or the split parts of one recording)."""
    topics = topics or TopicSelection()
    bag_paths = [Path(p) for p in paths]
    if not bag_paths:
        raise BagError('no bag given')
    for path in bag_paths:
        if not path.exists():
            raise BagError(f'{path}: no such file or directory')
    wanted = {'camera': topics.camera, 'camera_info': topics.camera_info,
              'odometry': topics.odometry}
    expected = {'camera': IMAGE_TYPES, 'camera_info': (CAMERA_INFO_TYPE,),
                'odometry': (ODOMETRY_TYPE,)}
    found: dict[str, list[tuple[Path, str, int]]] = {role: [] for role in wanted}
    available: dict[Path, list[str]] = {}
    frames: list[tuple[int, int, int, Path]] = []
    odometry_parts: list[tuple[Path, list[tuple[int, Any]]]] = []
    camera_info: Any = None
    ros1_flags: set[bool] = set()
    per_file: dict[str, dict[str, int]] = {}
    for path in bag_paths:
        try:
            reader = AnyReader([path])
            reader.open()
        except Exception as exc:
            raise _open_error(path, exc) from exc
        try:
            ros1 = not reader.is2
            ros1_flags.add(ros1)
            available[path] = sorted({c.topic for c in reader.connections})
            conns = {}
            for role, topic in wanted.items():
                role_conns = [c for c in reader.connections if c.topic == topic]
                for conn in role_conns:
                    if conn.msgtype not in expected[role]:
                        raise BagError(
                            f'{path}: topic {topic} has type {conn.msgtype}, expected '
                            f'{" or ".join(expected[role])}')
                if role_conns:
                    found[role].append((path, role_conns[0].msgtype,
                                        sum(c.msgcount for c in role_conns)))
                    conns[role] = role_conns
            by_id = {c.id: role for role, cs in conns.items() for c in cs}
            counts = {role: 0 for role in wanted}
            current = topics.camera
            odometry: list[tuple[int, Any]] = []
            odometry_parts.append((path, odometry))
            read_conns = [c for cs in conns.values() for c in cs]
            # ROS1: image chunks decompressed only up to each frame's stamp
            messages: Iterator[tuple[Any, int, Any]] = (
                _ros1_messages(cast(Ros1Reader, reader.readers[0]), read_conns,
                               stamp_only={c.id for c in conns.get('camera', [])}) if ros1
                else reader.messages(connections=read_conns))
            try:
                for conn, log_ns, raw in messages:
                    role = by_id[conn.id]
                    current = conn.topic
                    counts[role] += 1
                    if role == 'camera':
                        stamp = _header_stamp_ns(raw, ros1) or log_ns
                        frames.append((log_ns, stamp, counts[role], path))
                    elif role == 'odometry':
                        msg: Any = reader.deserialize(raw, conn.msgtype)
                        odometry.append((stamp_to_ns(msg.header.stamp) or log_ns, msg))
                    elif camera_info is None:
                        camera_info = reader.deserialize(raw, conn.msgtype)
            except BagError:
                raise
            except Exception as exc:
                raise BagError(f'{path}: topic {current}: cannot read message '
                               f'({str(exc).strip() or type(exc).__name__})') from exc
            per_file[str(path)] = {wanted[r]: n for r, n in counts.items()}
        finally:
            reader.close()
    if len(ros1_flags) > 1:
        raise BagError(f'{_names(bag_paths)}: ROS1 and ROS 2 bags cannot be replayed together')
    camera_types = {t for _, t, _ in found['camera']}
    if len(camera_types) > 1:
        raise BagError(f'{_names(bag_paths)}: topic {topics.camera} has several types '
                       f'({", ".join(sorted(camera_types))})')
    for role, topic in wanted.items():
        if not found[role]:
            where = _names(bag_paths)
            have = sorted({t for ts in available.values() for t in ts})
            raise BagError(f'{where}: topic {topic} not found (topics: {", ".join(have)})')
        if sum(n for _, _, n in found[role]) == 0:
            raise BagError(f'{_names([p for p, _, _ in found[role]])}: topic {topic} has no '
                           'messages')
    counted = {'camera': len(frames), 'odometry': sum(len(p) for _, p in odometry_parts),
               'camera_info': int(camera_info is not None)}
    for role, topic in wanted.items():
        if counted[role] == 0:
            raise BagError(f'{_names(bag_paths)}: topic {topic} has no messages')
    frames.sort(key=lambda f: (f[0], f[1]))
    refs = [FrameRef(index=i, stamp_ns=stamp, log_ns=log_ns)
            for i, (log_ns, stamp, _, _) in enumerate(frames)]
    jumps = find_odometry_jumps(odometry_parts)
    unique: list[tuple[int, Any]] = []
    for stamp, msg in sorted((item for _, part in odometry_parts for item in part),
                             key=lambda item: item[0]):
        if not unique or stamp > unique[-1][0]:
            unique.append((stamp, msg))
    try:
        states = [odometry_to_ego_state(msg) for _, msg in unique]
    except ValueError as exc:
        raise BagError(f'{_names(bag_paths)}: topic {topics.odometry}: {exc}') from exc
    # header stamps, or the bag's log time where a recorder left them zero
    track = OdometryTrack(
        t=np.array([stamp * 1e-9 for stamp, _ in unique]), x=np.array([s.x for s in states]),
        y=np.array([s.y for s in states]), yaw=np.unwrap(np.array([s.yaw for s in states])),
        speed=np.array([s.speed for s in states]),
        yaw_rate=np.array([s.yaw_rate for s in states]),
        unreliable=_merged((j.to_s, j.newest_s) for j in jumps))
    return BagIndex(paths=bag_paths, topics=topics, camera_type=camera_types.pop(),
                    frames=refs, odometry_msgs=[m for _, m in unique], odometry=track,
                    odometry_stamps_ns=[stamp for stamp, _ in unique],
                    camera_info=camera_info, ros1=ros1_flags.pop(), per_file=per_file,
                    odometry_jumps=jumps)


def find_odometry_jumps(parts: Sequence[tuple[Path, Sequence[tuple[int, Any]]]]
                        ) -> list[OdometryJump]:
    """Where the odometry's stamps go back, reading each bag in its own order and the bags
    in the order their odometry starts (split parts given out of order are no jump; parts
    that overlap in time are)."""
    ordered = sorted((part for part in parts if part[1]), key=lambda part: part[1][0][0])
    jumps: list[OdometryJump] = []
    newest: int | None = None
    previous: int | None = None
    for path, samples in ordered:
        for stamp, _ in samples:
            if previous is not None and newest is not None and stamp < previous:
                jumps.append(OdometryJump(str(path), stamp * 1e-9, newest * 1e-9))
            previous = stamp
            newest = stamp if newest is None else max(newest, stamp)
    return jumps


def _merged(windows: Iterable[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """Overlapping (start, end) windows joined, sorted by start."""
    merged: list[tuple[float, float]] = []
    for start, end in sorted(windows):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], end))
        else:
            merged.append((start, end))
    return tuple(merged)


def iter_frames(index: BagIndex, wanted: set[int]) -> Iterator[tuple[FrameRef, Any]]:
    """The camera messages whose ordinal is in `wanted`, deserialised, in order.

    Only the bag log times of wanted frames are read (a shard or a stride reads no other
    frame from a ROS1 bag, and nothing outside the wanted span from a ROS 2 bag); a ROS1
    frame's pixels stay in its decompressed chunk, not copied out.
    """
    by_log: dict[int, list[FrameRef]] = {}
    for ref in index.frames:
        by_log.setdefault(ref.log_ns, []).append(ref)
    times = {ref.log_ns for ref in index.frames if ref.index in wanted}
    if not times:
        return
    seen: dict[int, int] = {}
    with AnyReader(index.paths) as reader:
        conns = [c for c in reader.connections if c.topic == index.topics.camera]
        messages: Iterator[tuple[Any, int, Any]]
        if reader.is2:
            messages = reader.messages(connections=conns, start=min(times),
                                       stop=max(times) + 1)
        else:   # split bags merged in log time, as AnyReader.messages does
            messages = heapq.merge(*(
                _ros1_messages(cast(Ros1Reader, part), [c for c in conns if c.owner is part],
                               times=times, whole=True)
                for part in reader.readers), key=lambda message: message[1])
        for conn, log_ns, raw in messages:
            refs = by_log.get(log_ns, [])
            k = seen.get(log_ns, 0)
            seen[log_ns] = k + 1
            if k >= len(refs):
                continue
            ref = refs[k]
            if ref.index in wanted:
                yield ref, reader.deserialize(raw, conn.msgtype)


def bag_topics(paths: Sequence[Path]) -> set[str]:
    """The topics the bags hold (connections only, no message is read)."""
    topics: set[str] = set()
    for path in paths:
        with AnyReader([Path(path)]) as reader:
            topics.update(c.topic for c in reader.connections)
    return topics


def messages_by_stamp(index: BagIndex, topic: str) -> dict[int, Any]:
    """Every message of a topic with a header, deserialised, by its header stamp (ns)."""
    found: dict[int, Any] = {}
    with AnyReader(index.paths) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise BagError(f'{_names(index.paths)}: topic {topic} not found')
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            found[stamp_to_ns(msg.header.stamp) or log_ns] = msg
    return found


def select_frames(frames: Sequence[FrameRef], stride: int = 1, max_frames: int | None = None
                  ) -> list[FrameRef]:
    """Every stride-th frame, at most max_frames of them."""
    if stride < 1:
        raise ValueError('stride must be at least 1')
    chosen = list(frames[::stride])
    return chosen[:max_frames] if max_frames is not None else chosen
