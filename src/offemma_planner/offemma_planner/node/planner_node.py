"""planner_node: pairs the visual prompt with odometry, plans on worker threads, publishes.

The ROS wiring around the Planner, as a lifecycle node: configure builds the planner
(configs, legend, backend, model) and its PlanWorker threads; activate subscribes to the
image `visual_prompt` names, odometry, labels and camera_info; deactivate stops input and
output; cleanup releases the model; autostart (the default) configures and activates. The
Path goes in the odometry frame by default, with the plan guard's memory as an OccupancyGrid;
an input silent for input_timeout_s gives one stop path. What the callbacks and workers
decide lives in offemma_planner.node's plain modules, through shared_state.SharedState.
"""

from __future__ import annotations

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
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from offemma_msgs_py import ImageConversionError, rclpy_types, stamp_to_sec, topics
from offemma_msgs_py.diagnostics import make_diagnostic_array
from offemma_msgs_py.image_wire import WireImage, decode_image
from offemma_msgs_py.lifecycle_phase import LifecyclePhase
from offemma_msgs_py.qos import (
    CAMERA_INFO_QOS,
    ODOMETRY_QOS,
    PLAN_QOS,
    image_qos_keeping,
    input_qos,
)
from offemma_msgs_py.spin import spin_until_signalled
from offemma_planner.node.declared_parameters import (
    PlannerNodeParameters,
    declare_parameters,
    planner_changes,
    resolve_topic_overrides,
)
from offemma_planner.node.diagnostics import InputTopics
from offemma_planner.node.inputs import odometry_sample, warm_up_odometry
from offemma_planner.node.outputs import GRID_OUTPUT, PlannerOutputs, path_frame_of
from offemma_planner.node.params import node_value_problem
from offemma_planner.node.plan_worker import PlanWorker, close_planner
from offemma_planner.node.planner_switch import PlannerSwitch
from offemma_planner.node.shared_state import SharedState

NODE_NAME = 'planner_node'
READY_MESSAGE = 'planner_node ready'
SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
#: How often (s, wall time) the lost-input rule is checked while active.
INPUT_CHECK_PERIOD_S = 0.1

# /clock as rclpy's own time source subscribes to it.
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)

# The outputs go without rclpy's default QoS event handlers (each a waitable the executor
# re-adds at every wake-up, about 18 us, some 17 wake-ups a frame); the inputs count theirs.
OUTPUT_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


class PlannerNode(LifecycleNode):
    """The OFF-EMMA planner node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._types = rclpy_types()
        overrides = getattr(self, '_parameter_overrides', {})
        named = resolve_topic_overrides(overrides, self.resolve_topic_name)
        unknown = declare_parameters(self.declare_parameter, overrides)
        if unknown:
            self.get_logger().warning(f'ignoring unknown parameter(s): {", ".join(unknown)}')
        self._params = PlannerNodeParameters(lambda name: self.get_parameter(name).value)
        self._phase: LifecyclePhase[SharedState] = LifecyclePhase()
        self._switch = PlannerSwitch()
        prompt = self._params.planner_config().visual_prompt
        self._topics = InputTopics(
            odometry=named['odometry_topic'], camera_info=named['camera_info_topic'],
            image=self.resolve_topic_name(self._params.image_topic(prompt)),
            labels=self.resolve_topic_name(topics.SEGMENTATION_LABELS))
        self._out = PlannerOutputs(self._types, path=self._output(Path, topics.PLANNER_PATH),
                                   chains=self._output(MarkerArray, topics.PLANNER_CHAINS),
                                   reasoning=self._output(String, topics.PLANNER_REASONING),
                                   diagnostics=self._output(DiagnosticArray,
                                                            topics.DIAGNOSTICS, qos=10),
                                   grid=self._output(*GRID_OUTPUT))
        self._out.active = False
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._workers: list[threading.Thread] = []
        self._inputs: list[Any] = []   # the subscriptions and the input timer, while active
        # Wall-clock (steady) timer: diagnostics go on while a replay pauses sim time.
        self._diag_timer = self.create_timer(self._params.diagnostics_period_s,
                                             self._publish_diagnostics,
                                             clock=RosClock(clock_type=ClockType.STEADY_TIME))
        if bool(self.get_parameter('autostart').value):
            if self.trigger_configure() != SUCCESS:
                raise ValueError(f'configure failed: {self._phase.failure}')
            self.trigger_activate()

    def _output(self, msg_type: Any, topic: str, qos: Any = PLAN_QOS) -> Any:
        return self.create_publisher(msg_type, topic, qos, event_callbacks=OUTPUT_EVENTS)

    @property
    def _state(self) -> SharedState:
        assert self._phase.built is not None, 'planner_node is not configured'
        return self._phase.built

    # -- lifecycle: configure builds, activate subscribes, deactivate stops, cleanup frees --

    def _build(self) -> SharedState:
        state = SharedState(self._params.planner_config(), in_flight=self._params.max_in_flight,
                            time_jump_tolerance_s=self._params.time_jump_tolerance_s,
                            on_time_jump=self._log_time_jump)
        state.inputs.watch.timeout_s = self._params.input_timeout_s
        return state

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if not self._phase.configure(self._build):
            self.get_logger().error(f'configure failed: {self._phase.failure}')
            self._publish_diagnostics()
            return FAILURE
        worker = PlanWorker(self._state, self._out, self.get_logger(),
                            labels_publishers=lambda: self.count_publishers(
                                topics.SEGMENTATION_LABELS),
                            settings=self._params)
        self._skip = worker.skip
        self._workers = [threading.Thread(target=worker.run, args=(n,), daemon=True,
                                          name=f'planner-worker-{n}')
                         for n in range(self._state.in_flight)]
        for thread in self._workers:
            thread.start()
        planner, config = self._state.planner, self._state.planner.config
        self.get_logger().info(
            f'configured: backend {planner.backend.name} ({planner.backend.model}), method '
            f'{config.method}, {planner.samples} chain(s)')
        return SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # Subscriptions last: a publisher that waits for a matched subscriber then knows
        # the backend is loaded and frames will be planned.
        self._inputs = self._subscribe()
        self._out.active = True
        self._phase.activate()
        self.get_logger().info(
            f'{READY_MESSAGE}: image {self._topics.image} (visual_prompt '
            f'{self._state.planner.config.visual_prompt}), odometry {self._topics.odometry}, '
            f'camera_info {self._topics.camera_info}, input_qos {self._params.input_qos}, '
            f'path_frame {self._params.path_frame}')
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._out.active = False
        for entity in self._inputs:
            (self.destroy_timer if hasattr(entity, 'timer_period_ns')
             else self.destroy_subscription)(entity)
        self._inputs.clear()
        self._state.deactivated()
        self._phase.deactivate()
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        self._phase.cleanup()
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._out.active = False
        self.close()
        self._phase.shutdown()
        return SUCCESS

    def _subscribe(self) -> list[Any]:
        """The input subscriptions (vehicle inputs by input_qos, their incompatible-QoS
        events counted) and the lost-input timer."""
        events, choice = self._state.qos_events, self._params.input_qos
        warm_up_odometry()   # rosbags' reader built now, not on the first sample
        image_qos = image_qos_keeping(self._state.in_flight)   # K frames sent at once kept
        prompt = self._state.planner.config.visual_prompt
        camera_qos = input_qos(image_qos, choice) if prompt in ('raw', 'none') else image_qos
        t = self._topics
        made = [
            self.create_subscription(Odometry, t.odometry, self._on_odometry,
                                     input_qos(ODOMETRY_QOS, choice), raw=True,
                                     event_callbacks=events.callbacks(t.odometry)),
            # images as raw CDR bytes, decoded by image_wire: rclpy's copy costs more
            self.create_subscription(Image, t.image, self._decoded(self._on_image),
                                     camera_qos, raw=True,
                                     event_callbacks=events.callbacks(t.image)),
            self.create_subscription(Image, t.labels, self._decoded(self._state.on_labels),
                                     image_qos, raw=True),
            self.create_subscription(CameraInfo, t.camera_info, self._state.on_camera_info,
                                     input_qos(CAMERA_INFO_QOS, choice),
                                     event_callbacks=events.callbacks(t.camera_info)),
            self.create_timer(INPUT_CHECK_PERIOD_S, self._check_inputs,
                              clock=RosClock(clock_type=ClockType.STEADY_TIME))]
        if self._params.use_sim_time:
            made.append(self.create_subscription(Clock, topics.CLOCK, self._on_clock,
                                                 CLOCK_QOS))
        return made

    # -- parameters: on-set checks (and builds the planner), post-set applies ------------

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """On-set: build the planner the new values describe, or refuse them with the reason."""
        reason = self._switch.check(
            self._phase.built.planner if self._phase.built else None,
            self._params.planner_params(), planner_changes((p.name, p.value) for p in parameters),
            (node_value_problem(p.name, p.value) for p in parameters))
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        """Post-set: the values are set; the worker takes the planner built for them."""
        staged = self._switch.take()
        if self._phase.built is None:
            return
        self._state.change(staged, self._params.time_jump_tolerance_s,
                           self._params.input_timeout_s)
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
            state, frame_id = odometry_sample(raw)
        except ValueError as exc:
            self._state.count('odometry_rejected')
            self.get_logger().warning(f'odometry rejected: {exc}', throttle_duration_sec=5.0)
            return
        if self._state.on_odometry(state, frame_id):   # the first: a replay waits for this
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

    def _check_inputs(self) -> None:
        """The lost-input rule: one stop path when an input went silent (InputWatch)."""
        loss, pose, odometry_frame = self._state.check_inputs()
        if loss.publish_stop:
            where = path_frame_of(self._params.path_frame, self._state.planner.config.base_frame,
                                  odometry_frame, pose)
            self._out.stop(self.get_clock().now().nanoseconds * 1e-9, where)
            self.get_logger().error(f'{loss.message}: stop path published')
            self._publish_diagnostics()

    # -- outputs ----------------------------------------------------------------------

    def _publish_diagnostics(self) -> None:
        idle = self._phase.status(f'{self.get_name()}: planner', self.get_name())
        statuses = ([idle] if idle is not None else
                    self._state.statuses(self.get_name(), self._topics,
                                         self._params.input_ages_s))
        self._out.diagnostic_array(make_diagnostic_array(self.get_clock().now().to_msg(),
                                                         statuses))

    # -- shutdown ---------------------------------------------------------------------

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the workers (waiting up to timeout_s for the plans in flight), then the
        backends; nothing when not configured."""
        if self._phase.built is None:
            return
        self._state.stop()
        deadline = time.monotonic() + timeout_s
        for thread in self._workers:
            thread.join(timeout=max(0.0, deadline - time.monotonic()))
        if not any(thread.is_alive() for thread in self._workers):
            for planner in self._state.to_close():
                close_planner(planner, self.get_logger())
        self._workers = []


def main(args: list[str] | None = None) -> int:
    """`ros2 run offemma_planner planner_node`; exit 0 on SIGINT/SIGTERM (whenever it comes,
    even while a model loads), 1 when the node cannot start (bad parameter, missing model)."""
    return spin_until_signalled(args, NODE_NAME, PlannerNode, close=PlannerNode.close)


if __name__ == '__main__':
    import sys

    sys.exit(main())
