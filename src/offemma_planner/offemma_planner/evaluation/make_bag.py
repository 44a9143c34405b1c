"""offemma-make-bag: write a RELLIS-3D-like bag whose ground truth is known exactly.

Same topics, types and (by default) resolution as RELLIS-3D: rgb8 images on
/pylon_camera_node/image_raw with their camera_info, nav_msgs/Odometry on /odometry/filtered
(frame odom, child base_link, body-frame twist) at 50 Hz. The images are rendered from the
odometry's own poses (scene.py), so what the camera sees and what the odometry says agree.
Formats: ROS1 .bag (as RELLIS is distributed; lz4 chunks by default, bz2 or none on request),
ROS 2 mcap (zstd chunks) or sqlite3. lz4 is the ROS1 default because a replay pays for
decompression on every frame: a bz2 chunk of a 1920x1200 frame takes about 130 ms of CPU,
an lz4 one about 5 ms, for a bag about 5x larger (bench/bench_bag_read.py). The bag is
written beside its destination and moved there only when complete.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from offemma_msgs_py import make_header, numpy_to_image, rgb_to_compressed, topics, typestore_types
from offemma_msgs_py.odometry import yaw_to_quaternion
from offemma_planner.core.camera import RELLIS_DISTORTION, CameraModel
from offemma_planner.evaluation.drives import DRIVE_KINDS, Drive
from offemma_planner.evaluation.scene import SceneRenderer, SceneSpec

FORMATS = ('ros1', 'mcap', 'sqlite3')
START_TIME_S = 1_600_000_000.0  # bag clock at the drive's start (RELLIS was recorded in 2020)


@dataclass(frozen=True)
class BagSpec:
    """Everything that determines a generated bag."""

    fmt: str = 'ros1'
    frames: int = 20
    seed: int = 0
    rate_hz: float = 10.0
    odom_rate_hz: float = 50.0
    drive: str = 'arc'
    speed: float = 3.0
    curvature: float = 0.05
    period_s: float = 8.0
    width: int = 1920
    height: int = 1200
    lead_in_s: float = 2.0
    tail_s: float = 3.5
    compression: str = 'default'
    compressed_images: bool = False
    camera_topic: str = topics.CAMERA_IMAGE
    camera_info_topic: str = topics.CAMERA_INFO
    odometry_topic: str = topics.ODOMETRY

    @property
    def duration_s(self) -> float:
        return self.lead_in_s + (self.frames - 1) / self.rate_hz + self.tail_s


@dataclass(frozen=True)
class BagSummary:
    path: Path
    frames: int
    odometry: int
    duration_s: float
    size_bytes: int
    seconds: float


def _validate(spec: BagSpec) -> None:
    if spec.fmt not in FORMATS:
        raise ValueError(f'unknown format {spec.fmt!r} (one of {", ".join(FORMATS)})')
    if spec.frames < 1 or spec.width < 16 or spec.height < 16:
        raise ValueError('need at least one frame and an image of at least 16x16 pixels')
    if spec.rate_hz <= 0 or spec.odom_rate_hz <= 0 or spec.lead_in_s < 0 or spec.tail_s < 0:
        raise ValueError('rates must be positive, lead-in and tail not negative')
    allowed = {'ros1': ('default', 'bz2', 'lz4', 'none'),
               'mcap': ('default', 'zstd', 'none'),
               'sqlite3': ('default', 'none')}[spec.fmt]
    if spec.compression not in allowed:
        raise ValueError(f'compression {spec.compression!r} not available for {spec.fmt} '
                         f'(one of {", ".join(allowed)})')


def camera_info_msg(typestore: Any, camera: CameraModel, header: Any) -> Any:
    """A plumb_bob CameraInfo in either typestore's field names (ROS 1: K, ROS 2: k)."""
    cls = typestore.types['sensor_msgs/msg/CameraInfo']
    roi = typestore.types['sensor_msgs/msg/RegionOfInterest'](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    k = np.array(camera.k, dtype=np.float64)
    r = np.eye(3).ravel()
    p = np.array([camera.fx, 0, camera.cx, 0, 0, camera.fy, camera.cy, 0, 0, 0, 1, 0],
                 dtype=np.float64)
    d = np.array(RELLIS_DISTORTION, dtype=np.float64)
    names = {f.lower(): f for f in cls.__dataclass_fields__}
    values = {'d': d, 'k': k, 'r': r, 'p': p}
    return cls(header=header, height=camera.height, width=camera.width,
               distortion_model='plumb_bob', binning_x=0, binning_y=0, roi=roi,
               **{names[key]: value for key, value in values.items()})


def odometry_msg(typestore: Any, header: Any, *, x: float, y: float, yaw: float, speed: float,
                 yaw_rate: float) -> Any:
    types = typestore.types
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    cov = np.diag([0.01, 0.01, 1e6, 1e6, 1e6, 0.001]).ravel().astype(np.float64)
    pose = types['geometry_msgs/msg/PoseWithCovariance'](
        pose=types['geometry_msgs/msg/Pose'](
            position=types['geometry_msgs/msg/Point'](x=x, y=y, z=0.0),
            orientation=types['geometry_msgs/msg/Quaternion'](x=qx, y=qy, z=qz, w=qw)),
        covariance=cov)
    vec = types['geometry_msgs/msg/Vector3']
    twist = types['geometry_msgs/msg/TwistWithCovariance'](
        twist=types['geometry_msgs/msg/Twist'](linear=vec(x=speed, y=0.0, z=0.0),
                                               angular=vec(x=0.0, y=0.0, z=yaw_rate)),
        covariance=cov.copy())
    return types['nav_msgs/msg/Odometry'](header=header, child_frame_id=topics.BASE_FRAME,
                                          pose=pose, twist=twist)


def frame_times(spec: BagSpec) -> np.ndarray:
    """Camera stamps, seconds from the drive's start."""
    return spec.lead_in_s + np.arange(spec.frames) / spec.rate_hz


def odometry_times(spec: BagSpec) -> np.ndarray:
    n = math.floor(spec.duration_s * spec.odom_rate_hz + 1e-9) + 1
    return np.arange(n) / spec.odom_rate_hz


def drive_of(spec: BagSpec) -> Drive:
    return Drive(kind=spec.drive, speed=spec.speed, curvature=spec.curvature,
                 period_s=spec.period_s, duration_s=spec.duration_s)


def _track(drive: Drive) -> np.ndarray:
    """The drive's centreline, extended 40 m straight back and ahead so the track fills view."""
    s = drive.sample(np.linspace(0.0, drive.duration_s, max(200, int(drive.duration_s * 50))))
    back = -np.linspace(40.0, 0.5, 40)[:, None] * np.array([[1.0, 0.0]])
    ahead_dir = np.array([math.cos(s.yaw[-1]), math.sin(s.yaw[-1])])
    ahead = np.array([s.x[-1], s.y[-1]]) + np.linspace(0.5, 40.0, 40)[:, None] * ahead_dir
    return np.vstack([back, np.stack([s.x, s.y], axis=1), ahead])


def make_bag(out: Path, spec: BagSpec, *, force: bool = False) -> BagSummary:
    """Write the bag; raises ValueError or FileExistsError before anything is created."""
    _validate(spec)
    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(f'{out} exists (use --force to replace it)')
    started = time.perf_counter()
    drive = drive_of(spec)
    camera = CameraModel.rellis(spec.width, spec.height)
    renderer = SceneRenderer(camera, SceneSpec(track_xy=_track(drive), seed=spec.seed))
    ros1 = spec.fmt == 'ros1'
    typestore = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    types = typestore_types(typestore)
    serialize = typestore.serialize_ros1 if ros1 else typestore.serialize_cdr

    out.parent.mkdir(parents=True, exist_ok=True)
    workdir = Path(tempfile.mkdtemp(prefix=f'.{out.name}.', dir=out.parent))
    partial = workdir / out.name
    try:
        writer = _open_writer(partial, spec)
        image_type = 'sensor_msgs/msg/CompressedImage' if spec.compressed_images \
            else 'sensor_msgs/msg/Image'
        camera_conn = writer.add_connection(spec.camera_topic, image_type, typestore=typestore)
        info_conn = writer.add_connection(spec.camera_info_topic, 'sensor_msgs/msg/CameraInfo',
                                          typestore=typestore)
        odom_conn = writer.add_connection(spec.odometry_topic, 'nav_msgs/msg/Odometry',
                                          typestore=typestore)
        odom_t = odometry_times(spec)
        odom = drive.sample(odom_t)
        cam_t = frame_times(spec)
        cam = drive.sample(cam_t)
        events: list[tuple[float, int, int]] = [(t, 1, i) for i, t in enumerate(odom_t)]
        events += [(t, 0, i) for i, t in enumerate(cam_t)]
        events.sort()
        for t, kind, i in events:
            stamp = START_TIME_S + t
            ns = round(stamp * 1e9)
            if kind == 1:
                header = make_header(types, stamp, 'odom')
                msg = odometry_msg(typestore, header, x=float(odom.x[i]), y=float(odom.y[i]),
                                   yaw=float(odom.yaw[i]), speed=float(odom.speed[i]),
                                   yaw_rate=float(odom.yaw_rate[i]))
                writer.write(odom_conn, ns, serialize(msg, 'nav_msgs/msg/Odometry'))
                continue
            header = make_header(types, stamp, 'pylon_camera')
            rgb = renderer.render(float(cam.x[i]), float(cam.y[i]), float(cam.yaw[i]))
            if spec.compressed_images:
                image = rgb_to_compressed(types, rgb, header, fmt='jpeg', quality=90)
            else:
                image = numpy_to_image(types, rgb, 'rgb8', header)
            writer.write(camera_conn, ns, serialize(image, image_type))
            info = camera_info_msg(typestore, camera, make_header(types, stamp, 'pylon_camera'))
            writer.write(info_conn, ns, serialize(info, 'sensor_msgs/msg/CameraInfo'))
        writer.close()
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        partial.rename(out)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    size = sum(p.stat().st_size for p in out.rglob('*')) if out.is_dir() else out.stat().st_size
    return BagSummary(path=out, frames=spec.frames, odometry=len(odom_t),
                      duration_s=spec.duration_s, size_bytes=size,
                      seconds=time.perf_counter() - started)


def _open_writer(path: Path, spec: BagSpec) -> Any:
    if spec.fmt == 'ros1':
        writer1 = Ros1Writer(path)
        choice = 'lz4' if spec.compression == 'default' else spec.compression
        if choice != 'none':
            writer1.set_compression(Ros1Writer.CompressionFormat[choice.upper()])
        writer1.open()
        return writer1
    plugin = StoragePlugin.MCAP if spec.fmt == 'mcap' else StoragePlugin.SQLITE3
    writer2 = Ros2Writer(path, version=9, storage_plugin=plugin)
    if spec.fmt == 'mcap' and spec.compression in ('default', 'zstd'):
        writer2.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer2.open()
    return writer2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='offemma-make-bag',
        description='Write a RELLIS-3D-like bag (rendered off-road scene, exact odometry).')
    p.add_argument('out', type=Path, help='the bag to write (ROS1: a .bag file; ROS 2: a '
                   'directory)')
    p.add_argument('--format', dest='fmt', choices=FORMATS,
                   help='default: ros1 for a .bag name, else mcap')
    p.add_argument('--frames', type=int, default=20, help='camera frames (default 20)')
    p.add_argument('--seed', type=int, default=0, help='scene layout seed')
    p.add_argument('--rate', type=float, default=10.0, help='camera rate, Hz (default 10)')
    p.add_argument('--odom-rate', type=float, default=50.0, help='odometry rate, Hz')
    p.add_argument('--drive', choices=DRIVE_KINDS, default='arc')
    p.add_argument('--speed', type=float, default=3.0, help='m/s (default 3)')
    p.add_argument('--curvature', type=float, default=0.05,
                   help="1/m: the arc's curvature, the s-curve's amplitude (default 0.05)")
    p.add_argument('--period', type=float, default=8.0, help='s-curve period, s')
    p.add_argument('--width', type=int, default=1920)
    p.add_argument('--height', type=int, default=1200)
    p.add_argument('--lead-in', type=float, default=2.0,
                   help='seconds of odometry before the first frame (ego history)')
    p.add_argument('--tail', type=float, default=3.5,
                   help='seconds of odometry after the last frame (ground truth)')
    p.add_argument('--compression', default='default',
                   help='ros1: lz4 (default, cheap to read) | bz2 (smaller, about 25x the '
                   'CPU to read) | none; mcap: zstd (default) | none')
    p.add_argument('--compressed-images', action='store_true',
                   help='write sensor_msgs/CompressedImage (jpeg) instead of rgb8 Image')
    p.add_argument('--camera-topic', default=topics.CAMERA_IMAGE)
    p.add_argument('--camera-info-topic', default=topics.CAMERA_INFO)
    p.add_argument('--odometry-topic', default=topics.ODOMETRY)
    p.add_argument('--force', action='store_true', help='replace OUT if it exists')
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    fmt = args.fmt or ('ros1' if args.out.suffix == '.bag' else 'mcap')
    spec = BagSpec(fmt=fmt, frames=args.frames, seed=args.seed, rate_hz=args.rate,
                   odom_rate_hz=args.odom_rate, drive=args.drive, speed=args.speed,
                   curvature=args.curvature, period_s=args.period, width=args.width,
                   height=args.height, lead_in_s=args.lead_in, tail_s=args.tail,
                   compression=args.compression, compressed_images=args.compressed_images,
                   camera_topic=args.camera_topic, camera_info_topic=args.camera_info_topic,
                   odometry_topic=args.odometry_topic)
    try:
        summary = make_bag(args.out, spec, force=args.force)
    except (ValueError, FileExistsError, OSError) as exc:
        print(f'offemma-make-bag: error: {exc}', file=sys.stderr)
        return 2
    print(f'offemma-make-bag: wrote {summary.path} ({spec.fmt}, {summary.frames} frames '
          f'{spec.width}x{spec.height}, {summary.odometry} odometry, {summary.duration_s:.1f} s, '
          f'{summary.size_bytes / 1e6:.2f} MB, {summary.seconds:.1f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
