"""The replay's rclpy node: it publishes the bag's camera, camera_info and odometry on the
graph's input topics with /clock (the graph runs on sim time), subscribes to every output,
hands each output to the recorder, and keeps the answers until the pacing takes them."""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid, Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from offemma_msgs_py import (
    decode_reasoning,
    rclpy_types,
    sec_to_sec_nanosec,
    stamp_to_ns,
    stamp_to_sec,
)
from offemma_msgs_py import topics as topic_names
from offemma_msgs_py.image import ImageConversionError
from offemma_msgs_py.image_wire import decode_image, encode_image_message
from offemma_msgs_py.qos import CAMERA_INFO_QOS, ODOMETRY_QOS, PLAN_QOS, image_qos_keeping
from offemma_planner.evaluation.bags import ODOMETRY_TYPE
from offemma_planner.replay.errors import ReplayError
from offemma_planner.replay.recorder import McapRecorder
from offemma_planner.replay.settings import RunnerConfig
from offemma_planner.replay.wire import (
    GRID_QOS,
    GRID_TYPE,
    MARKER_ARRAY_TYPE,
    first_marker_stamp_ns,
    header_stamp_ns,
    odometry_cdr,
)

#: Seconds between looks at the graph's endpoints while waiting for them.
GRAPH_POLL_S = 0.02
#: After the graph's endpoints matched ours, before the first frame: the pairs inside the
#: graph (segment node -> planner) match in the same discovery round; the graph's Fast DDS
#: profiles announce every participant each 0.25 s (config/fastdds_*.xml).
GRAPH_SETTLE_S = 0.25
#: How long the camera reader's report is awaited before a probe writer asks again, and
#: again after each probe (see confirm_camera_reader).
CAMERA_PROBE_EVERY_S = 0.3


def _key(stamp_sec: float) -> int:
    """Microsecond key of a float stamp (reasoning records carry float seconds)."""
    return round(stamp_sec * 1e6)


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
        # /diagnostics first: the segment node reports our camera writer matched the moment
        # its reader matches it, and a report sent before its writer has matched this reader
        # is lost (endpoints are announced in the order they are made)
        self.diagnostics_sub = n.create_subscription(
            DiagnosticArray, topic_names.DIAGNOSTICS, self._on_diagnostics, 10)
        # no default QoS event handlers on what the replay publishes: the executor would add
        # each to its wait set at every wake-up, and the graph's subscriptions report an
        # incompatible QoS themselves (planner_node.OUTPUT_EVENTS)
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self.clock_pub = n.create_publisher(Clock, topic_names.CLOCK, clock_qos,
                                            event_callbacks=quiet)
        image_qos = image_qos_keeping(config.in_flight)   # frames sent ahead kept until taken
        self._image_qos, self._quiet = image_qos, quiet
        self.image_pub = n.create_publisher(Image, topic_names.CAMERA_IMAGE, image_qos,
                                            event_callbacks=quiet)
        # a second camera writer made only to have the segment node report again (see
        # confirm_camera_reader); None when there is none
        self._camera_probe: Any = None
        self.first_frame_at: float | None = None   # wall time the first frame went out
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
        n.create_subscription(OccupancyGrid, topic_names.GUARD_TRAVERSABILITY, self._on_grid,
                              GRID_QOS, raw=True)
        # raw bytes, decoded by image_wire: rclpy's copy of a camera-size image costs more
        self.segmentation_subs = [
            n.create_subscription(Image, topic, self._on_segmentation(topic), image_qos,
                                  raw=True)
            for topic in config.segmentation_topics]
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

    def _on_grid(self, raw: bytes) -> None:
        self._record_cdr(topic_names.GUARD_TRAVERSABILITY, GRID_TYPE, raw, header_stamp_ns(raw))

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
        if self.first_frame_at is None:
            self.first_frame_at = time.time()   # report.json's startup (bench_startup)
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
        turn is lost (a BEST_EFFORT reader loses it silently), and with frames in flight the
        first K would all be. A segment node runs where config.segment_node says so or its
        outputs have a publisher. True at once when none runs (the planner takes the camera;
        the odometry handshake covers its participant) or it does not report the count;
        False on timeout.

        Its report can still be lost (sent before its writer matched our reader), and its
        periodic one follows sim time, which stands still until the first /clock: without a
        report soon, a second camera writer is made for a moment, whose match the node
        reports again; while it lives only a count of two proves ours matched."""
        if not self.config.segment_node and not self._segment_outputs_published():
            return True
        deadline = time.monotonic() + timeout_s
        next_probe = time.monotonic() + CAMERA_PROBE_EVERY_S
        try:
            with self._cond:
                while not self._camera_reader_matched():
                    why = self.abort_check()
                    if why:
                        raise ReplayError(why)
                    now = time.monotonic()
                    if now >= deadline:
                        return False
                    if now >= next_probe:
                        self._renew_camera_probe()
                        next_probe = now + CAMERA_PROBE_EVERY_S
                    self._cond.wait(max(0.0, min(deadline, next_probe) - now))
                return True
        finally:
            self._drop_camera_probe()

    def _camera_reader_matched(self) -> bool:
        """With self._cond held: the last report proves our camera writer matched (-1: a node
        that does not report the count)."""
        matched = self.camera_publishers_matched
        if matched is None or matched == 0:
            return False
        return matched < 0 or matched >= (2 if self._camera_probe is not None else 1)

    def _renew_camera_probe(self) -> None:
        """A new probe writer, the old one gone first: at most one lives at a time, so a
        report of two always counts ours."""
        self._drop_camera_probe()
        self._camera_probe = self.node.create_publisher(
            Image, topic_names.CAMERA_IMAGE, self._image_qos, event_callbacks=self._quiet)

    def _drop_camera_probe(self) -> None:
        probe, self._camera_probe = self._camera_probe, None
        if probe is not None:
            self.node.destroy_publisher(probe)

    def wait_for_graph(self, timeout_s: float, inner_since: float | None = None) -> None:
        """Until the graph's endpoints have matched ours: its subscriptions to our camera and
        odometry, and its reasoning publisher to our subscription. Matched, not merely
        discovered: a volatile sample sent before its pair matched is lost. Then, with a
        segment node, until it reports our camera matched on its side too, and at least
        GRAPH_SETTLE_S after the graph's own inner pairs were made: when our endpoints
        matched, or `inner_since` (monotonic s: a running graph's nodes activated again)."""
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
            why = self.abort_check()
            if why:
                raise ReplayError(why)
            if time.monotonic() > deadline:
                raise ReplayError(f'graph not found after {timeout_s:.0f} s: no '
                                  + ', no '.join(missing)
                                  + ' (is it running, in this namespace and ROS_DOMAIN_ID?)')
            time.sleep(GRAPH_POLL_S)
        settled = (time.monotonic() if inner_since is None else inner_since) + GRAPH_SETTLE_S
        # the camera pair's other side, where a segment node takes it (see there); as long
        # as the planner gets to report the first odometry sample
        wait_s = self.config.odometry_confirm_s
        if not self.confirm_camera_reader(wait_s):
            print(f'offemma-replay: warning: the segment node did not report '
                  f'{self.resolved(topic_names.CAMERA_IMAGE)} matched within {wait_s:.0f} s '
                  f'(input_publishers on /diagnostics); the first frames may be lost',
                  file=sys.stderr)
        time.sleep(max(0.0, settled - time.monotonic()))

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
