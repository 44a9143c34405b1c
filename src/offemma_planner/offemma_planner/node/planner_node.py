"""planner_node: pairs the visual prompt with odometry, plans on a worker thread, publishes.

A thin ROS adapter around offemma_planner.planning.planner.Planner:

- subscribes to the image the `visual_prompt` parameter names (overlay or mask from the
  segment node, the camera for raw; for none it still subscribes to the camera and plans
  on the camera's stamps, sending the model no image) and to odometry, kept in a bounded
  OdometryBuffer;
- a worker thread, never the executor thread, plans the newest frame once odometry covers
  its stamp (waiting up to history.wait_s), so subscriptions, parameter services and
  diagnostics keep running during a multi-second VLM call; frames that a newer one
  replaced while waiting are skipped and counted;
- checks every chain and the fused path against the segment node's labels of the frame's
  stamp (waiting up to guard.labels_wait_s for them) with the plan guard, and applies
  guard.mode (guarded_plan.guard_plan: report, chains or stop; docs/guard.md);
- publishes the fused nav_msgs/Path (stamped with the image stamp, in base_frame), the
  chains as a MarkerArray (unsafe ones red), a reasoning record for every frame it handles
  (planned, failed or skipped: trajectory null and `failure` says why; `guard` holds the
  verdicts), and /diagnostics once a second;
- resets its buffers when time jumps back (/clock with use_sim_time, or input stamps;
  node_inputs.NodeInputs with timeline.TimelineGuard decides);
- rebuilds the planner when a parameter is set at run time (planner_switch.PlannerSwitch:
  values the planner rejects are refused; topic parameters are read-only).

What the callbacks decide lives in plain modules the node calls under its one lock:
declared_parameters, node_inputs, planner_leases, plan_outcome, planned_record, node_stats
and node_diagnostics (docs/architecture.md).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from offemma_msgs_py import (
    ImageConversionError,
    encode_reasoning,
    image_to_rgb,
    rclpy_types,
    stamp_to_sec,
    topics,
    trajectory_to_path,
)
from offemma_msgs_py.diagnostics import make_diagnostic_array
from offemma_msgs_py.image_wire import WireImage, decode_image
from offemma_msgs_py.legend import load_legend
from offemma_msgs_py.qos import CAMERA_INFO_QOS, ODOMETRY_QOS, PLAN_QOS, image_qos_keeping
from offemma_msgs_py.spin import spin_until_signalled
from offemma_planner.backends import make_backend
from offemma_planner.core.history import OdometryBuffer
from offemma_planner.guard.plan_guard import PlanGuard, load_guard_config
from offemma_planner.node.chain_markers import chain_markers
from offemma_planner.node.declared_parameters import (
    converted_overrides,
    descriptor,
    planner_changes,
    planner_params,
    unknown_overrides,
)
from offemma_planner.node.diagnostics import planner_node_statuses
from offemma_planner.node.frame_guard import NodeGuard
from offemma_planner.node.frame_slot import Frame, FrameHistory, FrameSlot
from offemma_planner.node.inputs import NodeInputs, odometry_state, warm_up_odometry
from offemma_planner.node.params import planner_node_parameters
from offemma_planner.node.plan_outcome import Outcome, settle
from offemma_planner.node.planned_record import mark_stale, not_planned_record, planned_record
from offemma_planner.node.planner_leases import PlannerLeases
from offemma_planner.node.planner_switch import PlannerSwitch
from offemma_planner.node.stats import NodeStats
from offemma_planner.node.timeline import Source, TimelineGuard
from offemma_planner.planning.guarded_plan import GuardedPlan
from offemma_planner.planning.planner import Planner, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig

NODE_NAME = 'planner_node'
READY_MESSAGE = 'planner_node ready'

# /clock as rclpy's own time source subscribes to it.
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)

# The outputs go without rclpy's default QoS event handlers (incompatible QoS or type,
# logged): each is a waitable the executor adds to its wait set again at every wake-up
# (about 18 us), and a frame wakes the node about 17 times (odometry, /clock, images). A
# subscriber with incompatible QoS reports the mismatch itself; the inputs keep theirs,
# where a mismatch would silently starve the planner.
OUTPUT_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


class PlannerNode(Node):
    """The OFF-EMMA planner node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._types = rclpy_types()
        self._declare_parameters()
        config = PlannerConfig.from_params(self._planner_params())
        self._planners = PlannerLeases(Planner(config, make_backend(config)))
        self._switch = PlannerSwitch()

        self._odometry = OdometryBuffer(config.history_buffer_s)
        # max_in_flight workers plan side by side; as many frames may wait for them.
        self._in_flight = int(self.get_parameter('max_in_flight').value)
        self._slot = FrameSlot(self._odometry, capacity=self._in_flight)
        # One lock, the slot's, for everything the callbacks and the worker share.
        self._cond = self._slot.cond
        self._guard = NodeGuard(PlanGuard(load_guard_config(config.guard_file),
                                          load_legend(config.legend_file)),
                                self._cond, capacity=max(8, 2 * self._in_flight))
        self._timeline = TimelineGuard(float(self.get_parameter('time_jump.tolerance_s').value))
        self._stats = NodeStats()
        self._inputs = NodeInputs(timeline=self._timeline, stats=self._stats,
                                  odometry=self._odometry, slot=self._slot,
                                  labels=self._guard.labels, planners=self._planners,
                                  on_time_jump=self._log_time_jump)

        self._path_pub = self.create_publisher(Path, topics.PLANNER_PATH, PLAN_QOS,
                                               event_callbacks=OUTPUT_EVENTS)
        self._chains_pub = self.create_publisher(MarkerArray, topics.PLANNER_CHAINS, PLAN_QOS,
                                                 event_callbacks=OUTPUT_EVENTS)
        self._reasoning_pub = self.create_publisher(String, topics.PLANNER_REASONING,
                                                    PLAN_QOS, event_callbacks=OUTPUT_EVENTS)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10,
                                               event_callbacks=OUTPUT_EVENTS)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        prompt = config.visual_prompt
        self._image_topic = (self.get_parameter('image_topic').value
                             if prompt in ('raw', 'none') else topics.VISUAL_PROMPT_TOPICS[prompt])
        self._workers = [threading.Thread(target=self._work, args=(worker,), daemon=True,
                                          name=f'planner-worker-{worker}')
                         for worker in range(self._in_flight)]
        for thread in self._workers:
            thread.start()
        # Subscriptions last: a publisher that waits for a matched subscriber then knows
        # the backend is loaded and frames will be planned.
        # odometry as raw CDR too, read by node_inputs.odometry_state (50 Hz); its reader
        # built now, not on the first sample (a replay waits for that one's report)
        warm_up_odometry()
        self.create_subscription(Odometry, config.odometry_topic, self._on_odometry,
                                 ODOMETRY_QOS, raw=True)
        image_qos = image_qos_keeping(self._in_flight)   # K frames sent at once all kept
        # images as raw CDR bytes, decoded by image_wire: rclpy's copy of a frame costs more
        self.create_subscription(Image, self._image_topic, self._decoded(self._on_image),
                                 image_qos, raw=True)
        self.create_subscription(Image, topics.SEGMENTATION_LABELS,
                                 self._decoded(self._on_labels), image_qos, raw=True)
        self.create_subscription(CameraInfo, topics.CAMERA_INFO, self._on_camera_info,
                                 CAMERA_INFO_QOS)
        if self.get_parameter('use_sim_time').value:
            self.create_subscription(Clock, topics.CLOCK, self._on_clock, CLOCK_QOS)
        # Wall-clock (steady) timer: diagnostics go on while a replay pauses sim time.
        self._diag_timer = self.create_timer(
            float(self.get_parameter('diagnostics.period_s').value), self._publish_diagnostics,
            clock=RosClock(clock_type=ClockType.STEADY_TIME))
        planner = self._planners.current
        self.get_logger().info(
            f'{READY_MESSAGE}: backend {planner.backend.name} '
            f'({planner.backend.model}), method {config.method}, '
            f'{planner.samples} chain(s), image {self.resolve_topic_name(self._image_topic)}'
            f' (visual_prompt {prompt}), odometry '
            f'{self.resolve_topic_name(config.odometry_topic)}')

    # -- parameters -------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        overrides = getattr(self, '_parameter_overrides', {})
        converted = converted_overrides({name: p.value for name, p in overrides.items()})
        for name, value in converted.items():
            overrides[name] = Parameter(name, value=value)
        for spec in planner_node_parameters():
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        unknown = unknown_overrides(overrides)
        if unknown:
            self.get_logger().warning(f'ignoring unknown parameter(s): {", ".join(unknown)}')

    def _planner_params(self) -> dict[str, Any]:
        return planner_params(lambda name: self.get_parameter(name).value)

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """On-set: build the planner the new values describe, or refuse them with the reason."""
        changes = planner_changes((p.name, p.value) for p in parameters)
        reason = self._switch.stage(self._planners.current, self._planner_params(), changes)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        """Post-set: the values are set; the worker takes the planner built for them."""
        staged = self._switch.take()
        with self._cond:
            self._timeline.tolerance_s = float(self.get_parameter('time_jump.tolerance_s').value)
            if staged is None:
                return
            self._planners.replace(staged.planner, retire=staged.new_backend)
        self.get_logger().info(f'parameters {", ".join(sorted(staged.changed))} changed: planner '
                               f'rebuilt{" with a new backend" if staged.new_backend else ""}')

    # -- inputs -----------------------------------------------------------------------

    def _log_time_jump(self, why: str) -> None:
        self.get_logger().warning(f'time jumped back ({why}): odometry buffer and pending '
                                  'frame dropped')

    def _on_clock(self, msg: Clock) -> None:
        with self._cond:
            self._inputs.admit(Source.CLOCK, stamp_to_sec(msg.clock), time.monotonic())

    def _on_odometry(self, raw: bytes) -> None:
        try:
            state = odometry_state(raw)
        except ValueError as exc:
            with self._cond:
                self._stats.count('odometry_rejected')
            self.get_logger().warning(f'odometry rejected: {exc}', throttle_duration_sec=5.0)
            return
        with self._cond:
            first = self._inputs.on_odometry(state, time.monotonic())
        if first:   # a replay waits for this report before its first frame
            self._publish_diagnostics()

    def _decoded(self, handle: Callable[[WireImage], None]) -> Callable[[bytes], None]:
        """A raw image subscription's callback: bytes that are no Image are counted, logged
        and dropped (they carry no stamp to answer)."""
        def callback(raw: bytes) -> None:
            try:
                msg = decode_image(raw, self._types)
            except ImageConversionError as exc:
                with self._cond:
                    self._stats.count('images_undecodable')
                self.get_logger().warning(str(exc), throttle_duration_sec=5.0)
                return
            handle(msg)
        return callback

    def _on_labels(self, msg: WireImage) -> None:
        with self._cond:
            self._guard.on_labels(stamp_to_sec(msg.header.stamp), msg)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        with self._cond:
            self._guard.camera_info = msg

    def _on_image(self, msg: WireImage) -> None:
        stamp = stamp_to_sec(msg.header.stamp)
        with self._cond:
            superseded = self._inputs.on_image(msg, stamp, time.monotonic())
        if superseded is not None:
            self._skip(superseded, 'superseded', 'a newer frame arrived before it was planned')

    # -- planning (worker thread): take a frame -> is its odometry there -> plan -> publish

    def _work(self, worker: int) -> None:
        while (taken := self._take_frame(worker)) is not None:
            frame, history, planner, retired = taken
            for old in retired:
                self._close_planner(old)
            try:
                self._plan(frame, history, planner)
            except Exception as exc:  # noqa: BLE001 - the worker must survive anything
                with self._cond:
                    self._stats.count('plan_exceptions')
                self.get_logger().error(f'planning frame {frame.stamp:.3f} failed: '
                                        f'{type(exc).__name__}: {exc}')
                self._publish_record(not_planned_record(
                    planner, frame.stamp, f'exception: {type(exc).__name__}: {exc}'))
            finally:
                with self._cond:
                    self._planners.release(worker)

    def _take_frame(self, worker: int
                    ) -> tuple[Frame, FrameHistory, Planner, list[Planner]] | None:
        """The next frame (the newest, or the oldest waiting with frames in flight), once
        odometry covers its stamp or history.wait_s passed, with its history, the planner to
        plan it and the retired planners no other worker still uses; None: stopping."""
        with self._cond:
            frame = self._slot.take(lambda: self._planners.current.config)
            if frame is None:
                return None
            history = self._slot.history(frame.stamp, self._planners.current.config)
            planner, retired = self._planners.lease(worker, time.monotonic())
            return frame, history, planner, retired

    def _plan(self, frame: Frame, history: FrameHistory, planner: Planner) -> None:
        cfg = planner.config
        if isinstance(history, tuple):
            self._skip(frame, *history, planner=planner)
            return
        images = []
        if cfg.visual_prompt != 'none':
            try:
                images = [image_to_rgb(frame.msg)]
            except ValueError as exc:
                self._fail(frame, planner, f'bad_image: {exc}')
                return
        started = time.perf_counter()
        result = planner.plan(images=images, history=history, stamp=frame.stamp)
        latency_ms = (time.perf_counter() - started) * 1e3
        guarded = self._guard_plan(frame, result, cfg)
        result = guarded.plan
        record = planned_record(guarded, history, cfg, latency_ms=latency_ms,
                                waited_ms=(time.monotonic() - frame.received) * 1e3)
        with self._cond:
            outcome = settle(frame, guarded, latency_ms, timeline=self._timeline,
                             stats=self._stats, tally=self._guard.tally,
                             in_order=self._in_flight == 1)
        if outcome is Outcome.DISCARDED:
            return
        if outcome is Outcome.STALE:
            mark_stale(record)
        else:
            if not result.ok:
                self.get_logger().warning(f'frame {result.stamp:.3f}: {result.failure}',
                                          throttle_duration_sec=2.0)
            if guarded.stopped:
                why = guarded.fused.reason if guarded.fused else 'every chain was unsafe'
                self.get_logger().error(f'frame {result.stamp:.3f}: stop plan published '
                                        f'(plan guard): {why}', throttle_duration_sec=2.0)
            self._publish_plan(result, frame, cfg.base_frame, cfg.horizon_dt_s,
                               unsafe=guarded.unsafe_chains)
        self._publish_record(record)

    def _guard_plan(self, frame: Frame, result: PlanResult, cfg: PlannerConfig) -> GuardedPlan:
        """guard.mode applied to the plan, with the labels of the frame's stamp (waiting up to
        guard.labels_wait_s for them while a labels publisher exists; without them every
        verdict is unseen)."""
        # Wait only while something publishes labels: with no segment node there is
        # nothing to wait for, and every frame would be held for nothing.
        wait_s = cfg.guard_labels_wait_s if self.count_publishers(
            topics.SEGMENTATION_LABELS) else 0.0
        guarded = self._guard.apply(frame.stamp, result, cfg, wait_s,
                                    lambda: self._slot.stopping)
        if guarded.labels_error:
            self.get_logger().warning(f'frame {frame.stamp:.3f}: plan guard: '
                                      f'{guarded.labels_error}', throttle_duration_sec=5.0)
        return guarded

    def _skip(self, frame: Frame, reason: str, detail: str, *,
              planner: Planner | None = None) -> None:
        with self._cond:
            if not self._inputs.skipped(frame, reason):
                return
        self._publish_record(not_planned_record(planner or self._planners.current,
                                                frame.stamp, f'skipped_{reason}: {detail}'))

    def _fail(self, frame: Frame, planner: Planner, failure: str) -> None:
        with self._cond:
            self._stats.failed(failure)
        self.get_logger().warning(f'frame {frame.stamp:.3f}: {failure}',
                                  throttle_duration_sec=2.0)
        self._publish_record(not_planned_record(planner, frame.stamp, failure))

    # -- outputs ----------------------------------------------------------------------

    def _publish_record(self, record: dict[str, Any]) -> None:
        with contextlib.suppress(Exception):  # context shut down while stopping
            self._reasoning_pub.publish(String(data=encode_reasoning(record)))

    def _publish_plan(self, result: PlanResult, frame: Frame, base_frame: str,
                      dt: float, unsafe: frozenset[int]) -> None:
        header_stamp = frame.msg.header.stamp
        if result.trajectory is not None:
            path = trajectory_to_path(self._types, result.trajectory, frame.stamp, base_frame,
                                      dt)
            path.header.stamp = header_stamp   # exactly the image stamp, no float round trip
            self._path_pub.publish(path)
        header = self._types.Header(stamp=header_stamp, frame_id=base_frame)
        with contextlib.suppress(Exception):
            self._chains_pub.publish(chain_markers(self._types, result, header, unsafe))

    def _publish_diagnostics(self) -> None:
        ages = (float(self.get_parameter('diagnostics.warn_age_s').value),
                float(self.get_parameter('diagnostics.stale_age_s').value))
        name = self.get_name()
        with self._cond:
            stats = self._stats.snapshot()
            planner = self._planners.current
            now = time.monotonic()
            busy_s, in_flight = self._planners.busy_s(now), self._planners.in_flight
            inputs = [self._inputs.status(source, f'{name}: {label} input',
                                          self.resolve_topic_name(topic), ages, now)
                      for source, label, topic in
                      ((Source.ODOMETRY, 'odometry', planner.config.odometry_topic),
                       (Source.IMAGE, 'image', self._image_topic))]
            guard = self._guard.status(f'{name}: plan guard', planner.config.guard_mode,
                                       self.resolve_topic_name(topics.SEGMENTATION_LABELS))
        statuses = planner_node_statuses(name, stats, planner, busy_s=busy_s,
                                         max_in_flight=self._in_flight,
                                         frames_in_flight=in_flight, inputs=inputs, guard=guard)
        array = make_diagnostic_array(self.get_clock().now().to_msg(), statuses)
        with contextlib.suppress(Exception):
            self._diag_pub.publish(array)

    # -- shutdown ---------------------------------------------------------------------

    def _close_planner(self, planner: Planner) -> None:
        try:
            planner.close()
        except Exception as exc:  # noqa: BLE001 - closing must not stop anything
            self.get_logger().warning(f'closing backend {planner.backend.name}: {exc}')

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the workers (waiting up to timeout_s for the plans in flight) and the
        backends."""
        with self._cond:
            self._slot.stop()
        deadline = time.monotonic() + timeout_s
        for thread in self._workers:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        if not any(thread.is_alive() for thread in self._workers):
            for planner in self._planners.to_close():
                self._close_planner(planner)


def main(args: list[str] | None = None) -> int:
    """`ros2 run offemma_planner planner_node`; exit 0 on SIGINT/SIGTERM (whenever it comes,
    even while a model loads), 1 when the node cannot start (bad parameter, missing model)."""
    return spin_until_signalled(args, NODE_NAME, PlannerNode, close=PlannerNode.close)


if __name__ == '__main__':
    import sys

    sys.exit(main())
