"""Feeding a bag into the graph over real DDS and collecting what the graph answers.

ReplayNode publishes the bag's camera, camera_info and odometry on the graph's input topics
with /clock (the graph runs on sim time), subscribes to every output, and hands each output
to the recorder. Two pacings:

- lockstep: odometry up to the frame's stamp plus a look-ahead (so interpolation at the stamp
  is covered; long bursts are paced), /clock, then the frame;
  then wait for the planner's reasoning record for that stamp (it publishes one for every
  frame it handles, failed or skipped ones included) and its Path, or a timeout, which counts
  as a failure. Deterministic, nothing dropped.
- rate: the bag's timeline in real time times a factor, as a live vehicle would see it; a
  frame the graph drops (it plans the newest frame) is a failure.

GraphProcess starts `offemma-graph --use-sim-time` as a child process and stops it (SIGINT,
then SIGTERM, then SIGKILL: child_processes.stop_ladder, as offemma-graph stops its nodes).

run_frames is the loop: FrameFeeder sends odometry, /clock and frames; run_lockstep and
RatePlayer are the two pacings.
"""

from __future__ import annotations

import bisect
import collections
import contextlib
import math
import os
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, RegionOfInterest
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from offemma_msgs_py import (
    compressed_to_rgb,
    decode_reasoning,
    image_to_rgb,
    rclpy_types,
    sec_to_sec_nanosec,
    stamp_to_ns,
    stamp_to_sec,
)
from offemma_msgs_py import topics as topic_names
from offemma_msgs_py.image import ImageConversionError
from offemma_msgs_py.image_wire import (
    WireImage,
    decode_image,
    encode_image_message,
    wire_bad_frame,
    wire_pixels,
)
from offemma_msgs_py.memory import keep_large_buffers
from offemma_msgs_py.qos import CAMERA_INFO_QOS, ODOMETRY_QOS, PLAN_QOS, image_qos_keeping
from offemma_msgs_py.typestore import ROS2_STORE as _ROS2
from offemma_planner.evaluation.bags import (
    ODOMETRY_TYPE,
    BagIndex,
    FrameRef,
    camera_info_field,
    iter_frames,
    messages_by_stamp,
)
from offemma_planner.evaluation.scoring import Prediction
from offemma_planner.launcher.child_processes import READY_LINE, stop_ladder
from offemma_planner.launcher.graph import transport_environment
from offemma_planner.replay.prefetch import Prefetcher
from offemma_planner.replay.recorder import McapRecorder
from offemma_planner.replay.settings import Pacing, RunnerConfig


class ReplayError(RuntimeError):
    """The replay could not run (graph did not start, inputs never discovered)."""


@dataclass
class FrameOutcome:
    """What the graph answered for one frame (or why it did not)."""

    ref: FrameRef
    stamp: float
    reasoning: dict[str, Any] | None
    prediction: Prediction | None
    chains: list[Any]
    failure: str | None
    latency_s: float | None
    rgb: np.ndarray | None = field(default=None, repr=False)


def _key(stamp_sec: float) -> int:
    """Microsecond key of a float stamp (reasoning records carry float seconds)."""
    return round(stamp_sec * 1e6)


class GraphProcess:
    """offemma-graph as a child process, its output copied to a log file.

    The graph is told this process's pid (--parent-pid): it stops its nodes and exits when
    this process dies, even by SIGKILL or the OOM killer, instead of answering the next
    replay in the domain. Start it from a thread that outlives it (the main thread).
    """

    def __init__(self, args: Sequence[str], log_path: Path, env: dict[str, str] | None = None
                 ) -> None:
        self.args = [sys.executable, '-m', 'offemma_planner.launcher.graph', *args,
                     '--parent-pid', str(os.getpid())]
        self.log_path = Path(log_path)
        self.env = env
        self.ready = threading.Event()
        self.proc: subprocess.Popen[str] | None = None
        self._log: TextIO | None = None
        self._reader: threading.Thread | None = None
        self.tail: collections.deque[str] = collections.deque(maxlen=30)

    def death(self) -> str | None:
        """Why the graph is gone, or None while it runs."""
        if self.proc is None or self.proc.poll() is None:
            return None
        return (f'offemma-graph exited with status {self.proc.returncode} during the replay; '
                f'last lines:\n  ' + '\n  '.join(list(self.tail)[-10:]))

    def start(self) -> None:
        self._log = open(self.log_path, 'a', encoding='utf-8')  # noqa: SIM115 - closed in stop
        self._log.write('$ ' + ' '.join(self.args) + '\n')
        self._log.flush()
        self.proc = subprocess.Popen(self.args, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     env=self.env, start_new_session=True)
        self._reader = threading.Thread(target=self._pump, name='graph-log', daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self._write_log(line)
            self.tail.append(line.rstrip())
            if READY_LINE in line:
                self.ready.set()

    def wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.ready.wait(0.2):
            if self.proc is not None and self.proc.poll() is not None:
                raise ReplayError(f'offemma-graph exited with status {self.proc.returncode} '
                                  f'before it was ready; last lines:\n  '
                                  + '\n  '.join(list(self.tail)[-10:]))
            if time.monotonic() > deadline:
                raise ReplayError(f'offemma-graph not ready after {timeout_s:.0f} s (see '
                                  f'{self.log_path})')

    def stop(self, grace_s: float = 20.0) -> int | None:
        proc = self.proc
        if proc is None:
            return None
        # the whole session: offemma-graph and the nodes it started
        stop_ladder([proc], (grace_s, 5.0), send=lambda p, sig: os.killpg(p.pid, sig))
        if self._reader is not None:
            self._reader.join(2.0)
        self._write_log(f'# offemma-graph exited with status {proc.returncode}\n')
        self._close_log()
        return proc.returncode

    def _write_log(self, text: str) -> None:
        """Append to graph.log; a log that cannot be written (a full disk) is closed and the
        graph's output only kept in `tail`: it must not stop the replay or its shutdown."""
        if self._log is None:
            return
        try:
            self._log.write(text)
            self._log.flush()
        except OSError:
            self._close_log()

    def _close_log(self) -> None:
        log, self._log = self._log, None
        if log is not None:
            with contextlib.suppress(OSError):
                log.close()


_GRAPH_MODULES = {'offemma_planner.launcher.graph': 'offemma-graph',
                  'offemma_planner.node.planner_node': 'planner_node',
                  'offemma_segment.segment_node': 'segment_node'}
_GRAPH_SCRIPTS = {'offemma-graph': 'offemma-graph', 'planner_node': 'planner_node',
                  'segment_node': 'segment_node'}


def _graph_program(argv: Sequence[str]) -> str | None:
    """Which OFF-EMMA program a command line runs (python -m MODULE or a console script)."""
    for i, arg in enumerate(argv[:3]):
        if arg == '-m' and i + 1 < len(argv) and argv[i + 1] in _GRAPH_MODULES:
            return _GRAPH_MODULES[argv[i + 1]]
        if Path(arg).name in _GRAPH_SCRIPTS:
            return _GRAPH_SCRIPTS[Path(arg).name]
    return None


def _namespace_of(argv: Sequence[str]) -> str:
    """The namespace a graph (--namespace NS) or node (-r __ns:=/NS) command line runs in."""
    for i, arg in enumerate(argv):
        if arg == '--namespace' and i + 1 < len(argv):
            return '/' + argv[i + 1].strip('/')
        if arg.startswith('__ns:='):
            return '/' + arg[len('__ns:='):].strip('/')
    return '/'


def graphs_running(namespace: str, environ: dict[str, str] | None = None) -> list[str]:
    """The OFF-EMMA graph processes (offemma-graph, its nodes) already running on this host
    in this ROS domain and namespace, as 'pid N (program)': they would answer a replay's
    frames too. Read from /proc (Linux; processes of other users are not seen)."""
    env = os.environ if environ is None else environ
    domain = env.get('ROS_DOMAIN_ID', '').strip() or '0'
    wanted = '/' + namespace.strip('/')
    found: list[str] = []
    for proc in sorted(Path('/proc').glob('[0-9]*'), key=lambda p: int(p.name)):
        if int(proc.name) == os.getpid():
            continue
        try:
            argv = [a.decode('utf-8', 'replace')
                    for a in (proc / 'cmdline').read_bytes().split(b'\0') if a]
            program = _graph_program(argv)
            if program is None or _namespace_of(argv) != wanted:
                continue
            their = dict(item.decode('utf-8', 'replace').partition('=')[::2]
                         for item in (proc / 'environ').read_bytes().split(b'\0') if item)
        except OSError:   # gone meanwhile, or not ours to read
            continue
        if (their.get('ROS_DOMAIN_ID', '').strip() or '0') == domain:
            found.append(f'pid {proc.name} ({program})')
    return found


# -- rosbags messages -> rclpy messages -------------------------------------------------------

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


def prediction_of_path(msg: Any) -> Prediction | None:
    """The plan of a nav_msgs/Path: poses at their stamps' offsets, the origin dropped."""
    t0 = stamp_to_ns(msg.header.stamp)
    offsets, xy = [], []
    for pose in msg.poses:
        offset = (stamp_to_ns(pose.header.stamp) - t0) * 1e-9
        point = (float(pose.pose.position.x), float(pose.pose.position.y))
        if offset <= 1e-9:
            continue
        offsets.append(offset)
        xy.append(point)
    if not xy:
        return None
    return Prediction(offsets=np.array(offsets), xy=np.array(xy))


def use_graph_transport() -> str | None:
    """Give this process the Fast DDS transport offemma-graph gives its nodes (see
    graph.transport_environment), unless the user chose a profile; returns the profile.

    With the builtin transports our 512 KB shared-memory segment fills with image fragments
    and small odometry samples wait for a repair (seconds); the planner then skips frames.
    Must run before rclpy creates its first participant. Freed frame buffers stay in the
    process for the next frame, as in the nodes (offemma_msgs_py.memory).
    """
    keep_large_buffers()
    extra = transport_environment(os.environ)
    os.environ.update(extra)
    return extra.get('FASTRTPS_DEFAULT_PROFILES_FILE')


class ReplayNode:
    """The replay's rclpy node in its own context, spun by an executor thread."""

    def __init__(self, config: RunnerConfig, recorder: McapRecorder | None) -> None:
        self.config = config
        self.recorder = recorder
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        ns = '/' + config.namespace.strip('/') if config.namespace.strip('/') else '/'
        self.node = rclpy.create_node('offemma_replay', namespace=ns, context=self.context)
        clock_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
        n = self.node
        # no default QoS event handlers on what the replay publishes: the executor would add
        # each to its wait set at every wake-up, and the graph's subscriptions report an
        # incompatible QoS themselves (planner_node.OUTPUT_EVENTS)
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self.clock_pub = n.create_publisher(Clock, topic_names.CLOCK, clock_qos,
                                            event_callbacks=quiet)
        image_qos = image_qos_keeping(config.in_flight)   # frames sent ahead kept until taken
        self.image_pub = n.create_publisher(Image, topic_names.CAMERA_IMAGE, image_qos,
                                            event_callbacks=quiet)
        self.info_pub = n.create_publisher(CameraInfo, topic_names.CAMERA_INFO,
                                           CAMERA_INFO_QOS, event_callbacks=quiet)
        self.odom_pub = n.create_publisher(Odometry, topic_names.ODOMETRY, ODOMETRY_QOS,
                                           event_callbacks=quiet)
        self.oracle_pub = n.create_publisher(Image, config.oracle_labels_topic, image_qos,
                                             event_callbacks=quiet) \
            if config.oracle_labels_topic else None
        self._cond = threading.Condition()
        self.reasoning: dict[int, tuple[dict[str, Any], float]] = {}
        self.paths: dict[int, Any] = {}
        self.bad_records = 0
        self.newest_answered = -math.inf   # stamp of the newest reasoning record received
        self.graph_odometry_stamp = -math.inf   # the planner's newest odometry, last report
        self.segmented: set[int] = set()   # stamps the segment node has passed on, not awaited
        # camera publishers the segment node's reader has matched, as it last reported them
        # (None: no report yet; -1: a segment node that does not report them)
        self.camera_publishers_matched: int | None = None
        self._camera_topic = n.resolve_topic_name(topic_names.CAMERA_IMAGE)
        self._odometry_topic = n.resolve_topic_name(topic_names.ODOMETRY)
        # returns why the replay cannot go on (the graph died), checked while waiting
        self.abort_check: Callable[[], str | None] = lambda: None
        self.reasoning_sub = n.create_subscription(
            String, topic_names.PLANNER_REASONING, self._on_reasoning, PLAN_QOS)
        n.create_subscription(PathMsg, topic_names.PLANNER_PATH, self._on_path, PLAN_QOS)
        # recorded only: taken as bytes and written as they came
        n.create_subscription(MarkerArray, topic_names.PLANNER_CHAINS, self._on_chains,
                              PLAN_QOS, raw=True)
        # raw bytes, decoded by image_wire: rclpy's copy of a camera-size image costs more
        self.segmentation_subs = [
            n.create_subscription(Image, topic, self._on_segmentation(topic), image_qos,
                                  raw=True)
            for topic in config.segmentation_topics]
        n.create_subscription(DiagnosticArray, topic_names.DIAGNOSTICS, self._on_diagnostics,
                              10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self._spinner = threading.Thread(target=self._spin, name='replay-spin', daemon=True)
        self._spinner.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.1)
        except (ExternalShutdownException, RuntimeError):
            pass

    def resolved(self, topic: str) -> str:
        return self.node.resolve_topic_name(topic)

    def _record(self, topic: str, msg: Any, log_ns: int, serialized: bytes | None = None
                ) -> None:
        recorder = self.recorder
        if recorder is not None:
            self._recording(topic, lambda: recorder.write(self.resolved(topic), msg, log_ns,
                                                          serialized))

    def _record_cdr(self, topic: str, msgtype: str, data: bytes, log_ns: int) -> None:
        recorder = self.recorder
        if recorder is not None:
            self._recording(topic, lambda: recorder.write_cdr(self.resolved(topic), msgtype,
                                                              data, log_ns))

    def _recording(self, topic: str, write: Callable[[], None]) -> None:
        """One write to replay.mcap; a failure is logged (throttled), never raised:
        recording must not stop a replay."""
        try:
            write()
        except Exception as exc:  # noqa: BLE001 - see the docstring
            self.node.get_logger().warning(f'recording {topic} failed: {exc}',
                                           throttle_duration_sec=5.0)

    def _on_chains(self, raw: bytes) -> None:
        self._record_cdr(topic_names.PLANNER_CHAINS, MARKER_ARRAY_TYPE, raw,
                         first_marker_stamp_ns(raw))

    def _on_segmentation(self, topic: str) -> Callable[[bytes], None]:
        """Record a segmentation output (an image kept raw, the labels, as the bytes that
        came) and note its stamp (see wait_passed_on)."""
        def callback(raw: bytes) -> None:
            try:
                msg = decode_image(raw, rclpy_types())
            except ImageConversionError as exc:
                self.node.get_logger().warning(f'{topic}: {exc}', throttle_duration_sec=5.0)
                return
            self._record(topic, msg, stamp_to_ns(msg.header.stamp), raw)
            with self._cond:
                self.segmented.add(_key(stamp_to_sec(msg.header.stamp)))
                self._cond.notify_all()
        return callback

    def wait_passed_on(self, stamp: float, deadline: float) -> None:
        """With frames in flight: until the segment node has passed this frame on (it keeps
        only the newest frame, so the next one must wait for that), the frame is answered,
        or the deadline; at once when no segment node runs (the planner takes the camera)."""
        if not self._segment_outputs_published():
            return
        near = {_key(stamp) - 1, _key(stamp), _key(stamp) + 1}
        with self._cond:
            if self._wait_locked(lambda: bool(near & self.segmented)
                                 or any(k in self.reasoning for k in near), deadline):
                self.segmented -= near

    def _segment_outputs_published(self) -> bool:
        """Whether a segment node's outputs have matched the replay's readers (one runs)."""
        return any(sub.get_publisher_count() for sub in self.segmentation_subs)

    def _wait_locked(self, done: Callable[[], bool], deadline: float) -> bool:
        """With self._cond held: until done() or the wall deadline (False then); a graph
        that died meanwhile (abort_check) raises ReplayError."""
        while not done():
            why = self.abort_check()
            if why:
                raise ReplayError(why)
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return False
            self._cond.wait(min(remaining, 0.2))
        return True

    def _on_reasoning(self, msg: Any) -> None:
        try:
            record = decode_reasoning(msg.data)
            stamp = float(record['stamp'])
        except (ValueError, TypeError, KeyError):
            with self._cond:
                self.bad_records += 1
            return
        self._record(topic_names.PLANNER_REASONING, msg, round(stamp * 1e9))
        with self._cond:
            self.reasoning[_key(stamp)] = (record, time.monotonic())
            self.newest_answered = max(self.newest_answered, stamp)
            self._cond.notify_all()

    def _on_diagnostics(self, msg: Any) -> None:
        self._record(topic_names.DIAGNOSTICS, msg, stamp_to_ns(msg.header.stamp))
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if values.get('input_topic') == self._camera_topic:   # the segment node
                self._note_camera_reader(values.get('input_publishers'))
            if not (status.name.endswith(': odometry input')
                    and status.hardware_id == self._odometry_topic):
                continue
            try:
                stamp = float(values.get('newest_stamp', ''))
            except ValueError:
                continue
            with self._cond:
                self.graph_odometry_stamp = stamp
                self._cond.notify_all()

    def _note_camera_reader(self, publishers: str | None) -> None:
        try:
            matched = -1 if publishers is None else int(publishers)
        except ValueError:
            matched = -1
        with self._cond:
            self.camera_publishers_matched = matched
            self._cond.notify_all()

    def _on_path(self, msg: Any) -> None:
        self._record(topic_names.PLANNER_PATH, msg, stamp_to_ns(msg.header.stamp))
        with self._cond:
            self.paths[_key(stamp_to_sec(msg.header.stamp))] = msg
            self._cond.notify_all()

    # -- publishing ---------------------------------------------------------------------

    def publish_clock(self, stamp_sec: float) -> None:
        types = rclpy_types()
        sec, nanosec = sec_to_sec_nanosec(stamp_sec)
        msg = types.Clock(clock=types.Time(sec=sec, nanosec=nanosec))
        self.clock_pub.publish(msg)
        self._record(topic_names.CLOCK, msg, round(stamp_sec * 1e9))

    def publish_odometry(self, msgs: Sequence[Any], stamps_ns: Sequence[int],
                         paced: bool = True) -> None:
        """Publish odometry; the part of a burst beyond ODOMETRY_QOS's depth (what the
        graph's reader holds untaken) goes out in small groups, so that no sample is
        overwritten in a KEEP_LAST history before the graph has taken it."""
        for i, (msg, stamp_ns) in enumerate(zip(msgs, stamps_ns, strict=True)):
            data = odometry_cdr(msg, stamp_ns)
            self.odom_pub.publish(data)
            self._record_cdr(topic_names.ODOMETRY, ODOMETRY_TYPE, data, int(stamp_ns))
            if paced and i + 1 >= ODOMETRY_QOS.depth and (i + 1) % 20 == 0:
                time.sleep(0.01)

    def publish_frame(self, image: Any, info: Any | None, oracle: Any | None = None) -> None:
        """The frame, after its camera_info and (--oracle-labels) its ground-truth labels."""
        if oracle is not None and self.oracle_pub is not None:
            self.oracle_pub.publish(encode_image_message(oracle))
            self._record(self.config.oracle_labels_topic, oracle,
                         stamp_to_ns(oracle.header.stamp))
        if info is not None:
            self.info_pub.publish(info)
            self._record(topic_names.CAMERA_INFO, info, stamp_to_ns(info.header.stamp))
        self.image_pub.publish(encode_image_message(image))
        self._record(topic_names.CAMERA_IMAGE, image, stamp_to_ns(image.header.stamp))

    # -- waiting ------------------------------------------------------------------------

    def confirm_odometry(self, msg: Any, stamp_ns: int, timeout_s: float) -> bool:
        """Publish one odometry sample and wait until the planner's diagnostics report it.

        Endpoints match on each side separately: until the graph's reader has matched our
        writer, a burst of odometry would be lost beyond the writer's KEEP_LAST depth, and
        the first frames planned on a thinner history than the bag has. False on timeout."""
        stamp = stamp_ns * 1e-9
        self.publish_odometry([msg], [stamp_ns], paced=False)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            # the report has millisecond resolution; a graph still holding a newer run
            # resets on this older sample (time jumped back) and then reports exactly it
            while abs(self.graph_odometry_stamp - stamp) > 1.5e-3:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(min(remaining, 0.2))
        return True

    def confirm_camera_reader(self, timeout_s: float) -> bool:
        """Until the segment node reports a camera publisher matched on its reader's side
        (`input_publishers` on /diagnostics, sent at once when one matches). wait_for_graph
        sees our writer matched; a frame sent before the reader has matched the writer in
        turn is lost, and with frames in flight the first K would all be. A segment node
        runs where config.segment_node says so or its outputs have a publisher. True at once
        when none runs (the planner takes the camera; the odometry handshake covers its
        participant) or it does not report the count; False on timeout."""
        if not self.config.segment_node and not self._segment_outputs_published():
            return True
        with self._cond:   # -1: a node that does not report the count
            return self._wait_locked(lambda: self.camera_publishers_matched not in (None, 0),
                                     time.monotonic() + timeout_s)

    def wait_for_graph(self, timeout_s: float) -> None:
        """Until the graph's endpoints have matched ours: its subscriptions to our camera and
        odometry, and its reasoning publisher to our subscription. Matched, not merely
        discovered: a volatile sample sent before its pair matched is lost. Then, with a
        segment node, until it reports our camera matched on its side too."""
        deadline = time.monotonic() + timeout_s
        needs = {
            'a subscriber of ' + self.resolved(topic_names.CAMERA_IMAGE):
                lambda: self.image_pub.get_subscription_count() > 0,
            'a subscriber of ' + self.resolved(topic_names.ODOMETRY):
                lambda: self.odom_pub.get_subscription_count() > 0,
            'a publisher of ' + self.resolved(topic_names.PLANNER_REASONING):
                lambda: self.reasoning_sub.get_publisher_count() > 0,
        }
        while True:
            missing = [what for what, ok in needs.items() if not ok()]
            if not missing:
                break
            if time.monotonic() > deadline:
                raise ReplayError(f'graph not found after {timeout_s:.0f} s: no '
                                  + ', no '.join(missing)
                                  + ' (is it running, in this namespace and ROS_DOMAIN_ID?)')
            time.sleep(0.1)
        time.sleep(0.5)  # the other side of each pair, and the graph's own inner pairs
        # the camera pair's other side, where a segment node takes it (see there); as long
        # as the planner gets to report the first odometry sample
        wait_s = self.config.odometry_confirm_s
        if not self.confirm_camera_reader(wait_s):
            print(f'offemma-replay: warning: the segment node did not report '
                  f'{self.resolved(topic_names.CAMERA_IMAGE)} matched within {wait_s:.0f} s '
                  f'(input_publishers on /diagnostics); the first frames may be lost',
                  file=sys.stderr)

    def answering_nodes(self) -> list[str]:
        """The nodes publishing reasoning records to this replay (one graph: one)."""
        topic = self.resolved(topic_names.PLANNER_REASONING)
        return sorted(f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                      for info in self.node.get_publishers_info_by_topic(topic))

    def take(self, stamp: float, deadline: float) -> tuple[dict[str, Any] | None, Any | None]:
        """The reasoning record (and Path) of a frame, waiting until the wall deadline.

        A record that arrived after the deadline (while the caller was still busy, e.g.
        recording the frame it had just sent) is a timeout too, not an answer.
        """
        key = _key(stamp)
        with self._cond:
            while True:
                record = self._pop_near(self.reasoning, key)
                if record is not None or time.monotonic() >= deadline:
                    break
                why = self.abort_check()
                if why:
                    raise ReplayError(why)
                self._cond.wait(max(0.0, min(0.5, deadline - time.monotonic())))
            if record is not None and record[1] > deadline:
                record = None
            path = self._pop_near(self.paths, key)
            if record is not None and path is None and record[0].get('trajectory') is not None:
                grace = time.monotonic() + self.config.path_grace_s
                while path is None and time.monotonic() < grace:
                    self._cond.wait(max(0.0, grace - time.monotonic()))
                    path = self._pop_near(self.paths, key)
        if record is None:
            return None, path
        return record[0], path

    def has_reasoning(self, stamp: float) -> bool:
        key = _key(stamp)
        with self._cond:
            return any(k in self.reasoning for k in (key - 1, key, key + 1))

    def passed_over(self, stamp: float) -> bool:
        """Whether the planner answered a later frame and not this one: it never got it.

        The planner handles frames in stamp order and answers every frame it gets (skipped
        ones included), so a frame it has not answered when a later one is answered was
        dropped upstream (by the segment node or DDS, which keep the newest frame).
        """
        with self._cond:
            return self.newest_answered > stamp + 1e-3 and not any(
                k in self.reasoning for k in (_key(stamp) - 1, _key(stamp), _key(stamp) + 1))

    def wait_answer(self, stamp: float, deadline: float) -> None:
        """Until the frame is answered, passed over, or the deadline."""
        while time.monotonic() < deadline and not self.has_reasoning(stamp) \
                and not self.passed_over(stamp):
            why = self.abort_check()
            if why:
                raise ReplayError(why)
            with self._cond:
                self._cond.wait(max(0.0, min(0.2, deadline - time.monotonic())))

    @staticmethod
    def _pop_near(store: dict[int, Any], key: int) -> Any:
        for k in (key, key - 1, key + 1):
            if k in store:
                return store.pop(k)
        return None

    def close(self) -> None:
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            if self.context.ok():
                rclpy.shutdown(context=self.context)
            self._spinner.join(2.0)


def outcome_of(ref: FrameRef, record: dict[str, Any] | None, path: Any | None,
               latency_s: float | None, failure_if_none: str) -> FrameOutcome:
    """Combine a frame's reasoning record and Path into an outcome to score."""
    stamp = ref.stamp
    if record is None:
        return FrameOutcome(ref=ref, stamp=stamp, reasoning=None, prediction=None, chains=[],
                            failure=failure_if_none, latency_s=latency_s)
    chains = [c.get('trajectory') for c in record.get('chains') or []
              if isinstance(c, dict) and c.get('trajectory')]
    prediction = prediction_of_path(path) if path is not None else None
    trajectory = record.get('trajectory')
    if prediction is None and trajectory:
        try:
            prediction = Prediction.from_steps(trajectory, float(record.get('dt_s') or 1.0))
        except (TypeError, ValueError):
            prediction = None
    failure = record.get('failure')
    if trajectory is None:
        prediction = None
        failure = failure or 'no_plan'
    return FrameOutcome(ref=ref, stamp=stamp, reasoning=record, prediction=prediction,
                        chains=chains, failure=failure, latency_s=latency_s)


class FrameFeeder:
    """The bag's odometry, /clock and frames as the graph's inputs; both pacings use it.

    Odometry goes out in stamp order up to a limit, /clock never goes back, and each frame
    is sent with its camera_info stamped like it.
    """

    def __init__(self, node: ReplayNode, index: BagIndex, config: RunnerConfig) -> None:
        self.node, self.index, self.config = node, index, config
        self.odom = index.odometry_msgs
        self.odom_ns = index.odometry_stamps_ns
        self.pointer = 0       # the next odometry sample to send
        self.clock_ns = 0
        self.lookahead_ns = round(config.lookahead_s * 1e9)
        # --oracle-labels: the bag's ground-truth labels, sent with the frame of their stamp
        self.oracle = (messages_by_stamp(index, config.oracle_labels_topic)
                       if config.oracle_labels_topic else {})

    def clock_to(self, ns: int) -> None:
        if ns > self.clock_ns:
            self.clock_ns = ns
            self.node.publish_clock(ns * 1e-9)

    def odometry_until(self, limit_ns: int) -> None:
        """Every sample not sent yet up to limit_ns, as one (paced) burst."""
        start = self.pointer
        while self.pointer < len(self.odom) and self.odom_ns[self.pointer] <= limit_ns:
            self.pointer += 1
        self.node.publish_odometry(self.odom[start:self.pointer],
                                   self.odom_ns[start:self.pointer])

    def odometry_for(self, stamp_ns: int) -> None:
        """What a frame at stamp_ns needs sent before it (lockstep): /clock at the bag's first
        odometry stamp (or the frame's, if earlier), then the samples up to the frame's stamp
        plus the look-ahead."""
        self.clock_to(min(self.odom_ns[0], stamp_ns) if self.odom_ns else stamp_ns)
        self.odometry_until(stamp_ns + self.lookahead_ns)

    def next_odometry_ns(self, limit_ns: int) -> int | None:
        """The stamp of the next sample to send if it is at most limit_ns, else None."""
        if self.pointer < len(self.odom) and self.odom_ns[self.pointer] <= limit_ns:
            return self.odom_ns[self.pointer]
        return None

    def one_odometry(self) -> None:
        """The next sample alone, /clock at its stamp first."""
        i = self.pointer
        self.clock_to(self.odom_ns[i])
        self.node.publish_odometry(self.odom[i:i + 1], self.odom_ns[i:i + 1], paced=False)
        self.pointer += 1

    def start_at(self, ns: int) -> None:
        """Send no odometry stamped before ns: a block of frames deep into a bag (a shard, a
        resumed run) needs only the odometry its first frame's planner can hold."""
        self.pointer = max(self.pointer, bisect.bisect_left(self.odom_ns, ns))

    def confirm_first_odometry(self, first: FrameRef) -> None:
        """Send the first sample and wait until the planner reports it (see
        ReplayNode.confirm_odometry); a warning, not an error, when it does not."""
        i = self.pointer
        if i >= len(self.odom) or self.odom_ns[i] > first.stamp_ns + self.lookahead_ns:
            return
        self.clock_to(self.odom_ns[i])
        if not self.node.confirm_odometry(self.odom[i], self.odom_ns[i],
                                          self.config.odometry_confirm_s):
            print(f'offemma-replay: warning: the planner did not report the first odometry '
                  f'sample on {self.node.resolved(topic_names.ODOMETRY)} within '
                  f'{self.config.odometry_confirm_s:.0f} s (no planner diagnostics?); going on',
                  file=sys.stderr)
        self.pointer = i + 1

    def send_frame(self, ref: FrameRef, msg: Any) -> WireImage:
        """Publish a frame (and camera_info) at its stamp; returns the Image sent."""
        image = wire_image(msg, self.index.compressed, ref.stamp_ns)
        info_msg = self.index.camera_info
        info = rclpy_camera_info(info_msg, ref.stamp_ns) if info_msg is not None else None
        oracle = self.oracle.get(ref.stamp_ns)
        self.node.publish_frame(image, info, wire_image(oracle, False, ref.stamp_ns)
                                if oracle is not None else None)
        return image


def run_lockstep(feeder: FrameFeeder, frames: Iterator[tuple[FrameRef, Any]], *,
                 on_outcome: Callable[[FrameOutcome], None], keep_rgb: set[int]) -> None:
    """Each frame after its odometry and /clock; up to config.in_flight frames wait for their
    answers at once, each answered (or timed out) oldest first, so outcomes come in frame
    order. With frames in flight and a segment node that keeps fewer frames than that
    (config.segment_queue; 1, the newest, unless the replay started it), the next frame goes
    out once the segment node has passed this one on, so none is dropped in front of the
    planner.
    """
    node, config = feeder.node, feeder.config
    waiting: collections.deque[tuple[FrameRef, float, Any]] = collections.deque()

    def answer_oldest() -> None:
        ref, sent, image = waiting.popleft()
        record, path = node.take(ref.stamp, sent + config.timeout_s)
        latency = time.monotonic() - sent if record is not None else None
        outcome = outcome_of(ref, record, path, latency, 'timeout')
        if image is not None:
            outcome.rgb = frame_rgb(image)
        on_outcome(outcome)

    for ref, msg in frames:
        while len(waiting) >= config.in_flight:
            answer_oldest()
        feeder.odometry_for(ref.stamp_ns)
        feeder.clock_to(ref.stamp_ns)
        sent = time.monotonic()
        image = feeder.send_frame(ref, msg)
        waiting.append((ref, sent, image if ref.index in keep_rgb else None))
        if config.in_flight > config.segment_queue:
            node.wait_passed_on(ref.stamp, sent + config.timeout_s)
    while waiting:
        answer_oldest()


class RatePlayer:
    """The bag's timeline at rate_factor x real time; answers are collected as they come and
    a frame that is never answered (the graph plans the newest) fails as no_output."""

    def __init__(self, feeder: FrameFeeder, first_ns: int,
                 on_outcome: Callable[[FrameOutcome], None]) -> None:
        self.feeder, self.node, self.config = feeder, feeder.node, feeder.config
        self.on_outcome = on_outcome
        self.factor = max(self.config.rate_factor, 1e-3)
        self.first_ns = first_ns
        self.wall0 = time.monotonic()
        self.pending: collections.deque[tuple[FrameRef, float, np.ndarray | None]] = \
            collections.deque()

    def sleep_until(self, ns: int) -> None:
        """Until the wall time of a bag stamp, collecting answers meanwhile."""
        target = self.wall0 + (ns - self.first_ns) * 1e-9 / self.factor
        while True:
            self.drain(block=False)
            remaining = target - time.monotonic()
            if remaining <= 0:
                return
            time.sleep(min(remaining, 0.02))

    def drain(self, block: bool) -> None:
        """Hand on the outcomes of the frames sent, oldest first, as far as they are known
        (answered, passed over or timed out); block: wait for each until its deadline."""
        while self.pending:
            ref, sent, rgb = self.pending[0]
            deadline = sent + self.config.timeout_s
            if block:
                self.node.wait_answer(ref.stamp, deadline)
            answered = self.node.has_reasoning(ref.stamp)
            if not answered and not self.node.passed_over(ref.stamp) and \
                    time.monotonic() < deadline:
                return
            record, path = self.node.take(ref.stamp, time.monotonic())
            self.pending.popleft()
            latency = time.monotonic() - sent if record is not None else None
            outcome = outcome_of(ref, record, path, latency, 'no_output')
            outcome.rgb = rgb
            self.on_outcome(outcome)

    def odometry_until(self, limit_ns: int) -> None:
        """Odometry one sample at a time on the bag's timeline, /clock following it."""
        while (ns := self.feeder.next_odometry_ns(limit_ns)) is not None:
            self.sleep_until(ns)
            self.feeder.one_odometry()

    def play(self, frames: Iterator[tuple[FrameRef, Any]], last_ns: int,
             keep_rgb: set[int]) -> None:
        for ref, msg in frames:
            self.odometry_until(ref.stamp_ns)
            self.sleep_until(ref.stamp_ns)
            self.feeder.clock_to(ref.stamp_ns)
            image = self.feeder.send_frame(ref, msg)
            self.pending.append((ref, time.monotonic(),
                                 frame_rgb(image) if ref.index in keep_rgb else None))
        self.odometry_until(last_ns + self.feeder.lookahead_ns)
        self.drain(block=True)


def read_ahead(index: BagIndex, frames: Sequence[FrameRef], depth: int) -> Prefetcher:
    """The frames' messages in bag order, read on a thread of their own from now on
    (decompressing a frame is the loop's largest cost): started while the graph starts, the
    first frames are in memory when the loop wants them. close() it when done."""
    wanted = {f.index for f in frames}
    return Prefetcher(lambda: iter_frames(index, wanted), depth=depth)


def run_frames(node: ReplayNode, index: BagIndex, frames: Sequence[FrameRef], *, done: set[int],
               config: RunnerConfig, on_outcome: Callable[[FrameOutcome], None],
               keep_rgb: set[int] | None = None, reading: Prefetcher | None = None) -> None:
    """Publish the frames (skipping those in `done`) and hand each outcome to on_outcome.
    `reading`: read_ahead of exactly those frames, started earlier (closed here); by
    default the reading starts now."""
    keep_rgb = keep_rgb or set()
    todo = [f for f in frames if f.index not in done]
    if not todo:
        if reading is not None:
            reading.close()
        return
    frames_iter = reading if reading is not None else \
        read_ahead(index, todo, config.prefetch_frames)
    try:
        feeder = FrameFeeder(node, index, config)
        feeder.start_at(todo[0].stamp_ns - round(config.odometry_lead_s * 1e9))
        feeder.confirm_first_odometry(todo[0])
        if config.mode is Pacing.LOCKSTEP:
            # the first frame's odometry (history.buffer_s of it) while its pixels are read
            feeder.odometry_for(todo[0].stamp_ns)
            run_lockstep(feeder, frames_iter, on_outcome=on_outcome, keep_rgb=keep_rgb)
            return
        start = feeder.pointer
        first_ns = min(todo[0].stamp_ns, feeder.odom_ns[start] if start < len(feeder.odom_ns)
                       else todo[0].stamp_ns)
        RatePlayer(feeder, first_ns, on_outcome).play(frames_iter, todo[-1].stamp_ns,
                                                      keep_rgb)
    finally:
        frames_iter.close()
