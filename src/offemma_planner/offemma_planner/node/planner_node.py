"""planner_node: pairs the visual prompt with odometry, plans on worker threads, publishes.

The ROS wiring around offemma_planner.planning.planner.Planner: it subscribes to the image
`visual_prompt` names (the camera for raw and none), odometry, labels and camera_info; its
max_in_flight workers, never the executor thread, plan each frame once odometry covers its
stamp, apply guard.mode (docs/guard.md) and publish the fused Path, the chains, a reasoning
record for every frame it handles (planned, failed or skipped) and /diagnostics; a parameter
set at run time rebuilds the planner. What the callbacks and workers decide lives in the
plain modules of offemma_planner.node, reached through shared_state.SharedState, which holds
the one lock.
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
from offemma_msgs_py.qos import CAMERA_INFO_QOS, ODOMETRY_QOS, PLAN_QOS, image_qos_keeping
from offemma_msgs_py.spin import spin_until_signalled
from offemma_planner.node.chain_markers import chain_markers
from offemma_planner.node.declared_parameters import (
    PlannerNodeParameters,
    declare_parameters,
    planner_changes,
)
from offemma_planner.node.diagnostics import InputTopics
from offemma_planner.node.frame_slot import Frame, FrameHistory
from offemma_planner.node.inputs import odometry_state, warm_up_odometry
from offemma_planner.node.plan_outcome import Outcome, plan_problems
from offemma_planner.node.planner_switch import PlannerSwitch
from offemma_planner.node.shared_state import Record, SharedState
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
        unknown = declare_parameters(self.declare_parameter,
                                     getattr(self, '_parameter_overrides', {}))
        if unknown:
            self.get_logger().warning(f'ignoring unknown parameter(s): {", ".join(unknown)}')
        self._params = PlannerNodeParameters(lambda name: self.get_parameter(name).value)
        config = self._params.planner_config()
        # max_in_flight workers plan side by side; as many frames may wait for them.
        self._state = SharedState(config, in_flight=self._params.max_in_flight,
                                  time_jump_tolerance_s=self._params.time_jump_tolerance_s,
                                  on_time_jump=self._log_time_jump)
        self._switch = PlannerSwitch()
        image_topic = self._params.image_topic(config.visual_prompt)
        self._topics = InputTopics(odometry=self.resolve_topic_name(config.odometry_topic),
                                   image=self.resolve_topic_name(image_topic),
                                   labels=self.resolve_topic_name(topics.SEGMENTATION_LABELS))

        self._path_pub = self._output(Path, topics.PLANNER_PATH)
        self._chains_pub = self._output(MarkerArray, topics.PLANNER_CHAINS)
        self._reasoning_pub = self._output(String, topics.PLANNER_REASONING)
        self._diag_pub = self._output(DiagnosticArray, topics.DIAGNOSTICS, qos=10)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._workers = [threading.Thread(target=self._work, args=(worker,), daemon=True,
                                          name=f'planner-worker-{worker}')
                         for worker in range(self._state.in_flight)]
        for thread in self._workers:
            thread.start()
        # Subscriptions last: a publisher that waits for a matched subscriber then knows
        # the backend is loaded and frames will be planned.
        # odometry as raw CDR too, read by inputs.odometry_state (50 Hz); its reader
        # built now, not on the first sample (a replay waits for that one's report)
        warm_up_odometry()
        self.create_subscription(Odometry, config.odometry_topic, self._on_odometry,
                                 ODOMETRY_QOS, raw=True)
        image_qos = image_qos_keeping(self._state.in_flight)   # K frames sent at once all kept
        # images as raw CDR bytes, decoded by image_wire: rclpy's copy of a frame costs more
        self.create_subscription(Image, image_topic, self._decoded(self._on_image),
                                 image_qos, raw=True)
        self.create_subscription(Image, topics.SEGMENTATION_LABELS,
                                 self._decoded(self._state.on_labels), image_qos, raw=True)
        self.create_subscription(CameraInfo, topics.CAMERA_INFO, self._state.on_camera_info,
                                 CAMERA_INFO_QOS)
        if self._params.use_sim_time:
            self.create_subscription(Clock, topics.CLOCK, self._on_clock, CLOCK_QOS)
        # Wall-clock (steady) timer: diagnostics go on while a replay pauses sim time.
        self._diag_timer = self.create_timer(self._params.diagnostics_period_s,
                                             self._publish_diagnostics,
                                             clock=RosClock(clock_type=ClockType.STEADY_TIME))
        planner = self._state.planner
        self.get_logger().info(
            f'{READY_MESSAGE}: backend {planner.backend.name} ({planner.backend.model}), '
            f'method {config.method}, {planner.samples} chain(s), image {self._topics.image} '
            f'(visual_prompt {config.visual_prompt}), odometry {self._topics.odometry}')

    def _output(self, msg_type: Any, topic: str, qos: Any = PLAN_QOS) -> Any:
        return self.create_publisher(msg_type, topic, qos, event_callbacks=OUTPUT_EVENTS)

    # -- parameters: on-set checks (and builds the planner), post-set applies ------------

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """On-set: build the planner the new values describe, or refuse them with the reason."""
        changes = planner_changes((p.name, p.value) for p in parameters)
        reason = self._switch.stage(self._state.planner, self._params.planner_params(), changes)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        """Post-set: the values are set; the worker takes the planner built for them."""
        staged = self._switch.take()
        self._state.change(staged, self._params.time_jump_tolerance_s)
        if staged is not None:
            self.get_logger().info(
                f'parameters {", ".join(sorted(staged.changed))} changed: planner rebuilt'
                f'{" with a new backend" if staged.new_backend else ""}')

    # -- inputs -----------------------------------------------------------------------

    def _log_time_jump(self, why: str) -> None:
        self.get_logger().warning(f'time jumped back ({why}): odometry buffer and pending '
                                  'frame dropped')

    def _on_clock(self, msg: Clock) -> None:
        self._state.on_clock(stamp_to_sec(msg.clock))

    def _on_odometry(self, raw: bytes) -> None:
        try:
            state = odometry_state(raw)
        except ValueError as exc:
            self._state.count('odometry_rejected')
            self.get_logger().warning(f'odometry rejected: {exc}', throttle_duration_sec=5.0)
            return
        if self._state.on_odometry(state):   # the first: a replay waits for this report
            self._publish_diagnostics()

    def _decoded(self, handle: Callable[[WireImage], None]) -> Callable[[bytes], None]:
        """A raw image subscription's callback: bytes that are no Image are counted, logged
        and dropped (they carry no stamp to answer)."""
        def callback(raw: bytes) -> None:
            try:
                msg = decode_image(raw, self._types)
            except ImageConversionError as exc:
                self._state.count('images_undecodable')
                self.get_logger().warning(str(exc), throttle_duration_sec=5.0)
                return
            handle(msg)
        return callback

    def _on_image(self, msg: WireImage) -> None:
        superseded = self._state.on_image(msg, stamp_to_sec(msg.header.stamp))
        if superseded is not None:
            self._skip(superseded, 'superseded', 'a newer frame arrived before it was planned')

    # -- planning (workers): take a frame -> is its odometry there -> plan -> guard -> publish

    def _work(self, worker: int) -> None:
        while (work := self._state.take(worker)) is not None:
            for old in work.retired:
                self._close_planner(old)
            try:
                self._handle(work.frame, work.history, work.planner)
            except Exception as exc:  # noqa: BLE001 - the worker must survive anything
                record = self._state.raised(work.frame, work.planner, exc)
                self.get_logger().error(f'planning frame {work.frame.stamp:.3f} failed: '
                                        f'{type(exc).__name__}: {exc}')
                self._publish_record(record)
            finally:
                self._state.release(worker)

    def _handle(self, frame: Frame, history: FrameHistory, planner: Planner) -> None:
        if isinstance(history, tuple):   # its odometry is not there: (reason, detail)
            self._skip(frame, *history, planner=planner)
            return
        images = self._images(frame, planner)
        if images is None:
            return
        started = time.perf_counter()
        result = planner.plan(images=images, history=history, stamp=frame.stamp)
        latency_ms = (time.perf_counter() - started) * 1e3
        guarded = self._guard_plan(frame, result, planner.config)
        outcome, record = self._state.settle(frame, guarded, history, planner.config,
                                             latency_ms)
        if outcome is Outcome.PUBLISHED:
            warning, error = plan_problems(guarded)
            if warning:
                self.get_logger().warning(warning, throttle_duration_sec=2.0)
            if error:
                self.get_logger().error(error, throttle_duration_sec=2.0)
            self._publish_plan(guarded, frame, planner.config)
        if outcome is not Outcome.DISCARDED:   # discarded: its timeline restarted
            self._publish_record(record)

    def _images(self, frame: Frame, planner: Planner) -> list[Any] | None:
        """The images the model is shown (none for visual_prompt none); None: the frame's
        image is bad, and the frame failed."""
        if planner.config.visual_prompt == 'none':
            return []
        try:
            return [image_to_rgb(frame.msg)]
        except ValueError as exc:
            record = self._state.failed(frame, planner, f'bad_image: {exc}')
            self.get_logger().warning(f'frame {frame.stamp:.3f}: {record["failure"]}',
                                      throttle_duration_sec=2.0)
            self._publish_record(record)
            return None

    def _guard_plan(self, frame: Frame, result: PlanResult, cfg: PlannerConfig) -> GuardedPlan:
        """guard.mode applied to the plan, with the labels of the frame's stamp (waiting up to
        guard.labels_wait_s for them while a labels publisher exists: with no segment node
        every frame would be held for nothing; without labels every verdict is unseen)."""
        wait_s = cfg.guard_labels_wait_s if self.count_publishers(
            topics.SEGMENTATION_LABELS) else 0.0
        guarded = self._state.guard_plan(frame.stamp, result, cfg, wait_s)
        if guarded.labels_error:
            self.get_logger().warning(f'frame {frame.stamp:.3f}: plan guard: '
                                      f'{guarded.labels_error}', throttle_duration_sec=5.0)
        return guarded

    def _skip(self, frame: Frame, reason: str, detail: str, *,
              planner: Planner | None = None) -> None:
        record = self._state.skipped(frame, reason, detail, planner)
        if record is not None:
            self._publish_record(record)

    # -- outputs ----------------------------------------------------------------------

    def _publish_record(self, record: Record) -> None:
        with contextlib.suppress(Exception):  # context shut down while stopping
            self._reasoning_pub.publish(String(data=encode_reasoning(record)))

    def _publish_plan(self, guarded: GuardedPlan, frame: Frame, cfg: PlannerConfig) -> None:
        result, header_stamp = guarded.plan, frame.msg.header.stamp
        if result.trajectory is not None:
            path = trajectory_to_path(self._types, result.trajectory, frame.stamp,
                                      cfg.base_frame, cfg.horizon_dt_s)
            path.header.stamp = header_stamp   # exactly the image stamp, no float round trip
            self._path_pub.publish(path)
        header = self._types.Header(stamp=header_stamp, frame_id=cfg.base_frame)
        with contextlib.suppress(Exception):
            self._chains_pub.publish(chain_markers(self._types, result, header,
                                                   guarded.unsafe_chains))

    def _publish_diagnostics(self) -> None:
        statuses = self._state.statuses(self.get_name(), self._topics, self._params.input_ages_s)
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
        """Stop the workers (waiting up to timeout_s for the plans in flight), then the backends."""
        self._state.stop()
        deadline = time.monotonic() + timeout_s
        for thread in self._workers:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        if not any(thread.is_alive() for thread in self._workers):
            for planner in self._state.to_close():
                self._close_planner(planner)


def main(args: list[str] | None = None) -> int:
    """`ros2 run offemma_planner planner_node`; exit 0 on SIGINT/SIGTERM (whenever it comes,
    even while a model loads), 1 when the node cannot start (bad parameter, missing model)."""
    return spin_until_signalled(args, NODE_NAME, PlannerNode, close=PlannerNode.close)


if __name__ == '__main__':
    import sys

    sys.exit(main())
