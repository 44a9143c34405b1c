"""segment_node: the VP-Block as a ROS 2 lifecycle node (a thin adapter around
VisualPromptPipeline and SegmentWorker).

Subscribes to the front camera (sensor_msgs/Image, or CompressedImage with
image_transport:=compressed, on `<image_topic>/compressed` as image_transport names it) and
publishes, with the camera's header, the colour mask and the overlay (rgb8) and the label ids
(mono8) on offemma/segmentation/{mask,overlay,labels}.

Lifecycle: configure loads the legend and the stage-1 model (the pipeline) and starts the
worker (a failure leaves the node unconfigured, the reason in the log and on /diagnostics);
activate subscribes to the camera (and oracle labels) and publishes; deactivate destroys the
subscriptions and drops what is queued; cleanup releases the model. `autostart` (default
true) configures and activates at start. Run-time parameters: runtime_params.

Frames do not pile up: the subscription callback keeps the newest `queue_size` messages
(default 1: the newest frame only, a vehicle's behaviour), the worker segments them oldest
first, and a frame pushed out of the queue meanwhile is counted as dropped. offemma-replay
--in-flight K sets queue_size K. A frame that cannot be decoded (or segmented) is logged
(throttled), reported on /diagnostics, and passed on as a bad-frame image with its header and
the reason (offemma_msgs_py.image), so that the planner answers that frame at once as
`bad_image` instead of never. A parameter this node does not have is refused at start.

With `oracle_labels_topic` set, ground-truth labels of each frame's stamp (published by
offemma-replay --oracle-labels) replace stage 1's classes where they name one; a frame whose
oracle labels do not come within `oracle_wait_s` is segmented on its own and counted.
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import CompressedImage, Image

from offemma_msgs_py import topics
from offemma_msgs_py.diagnostics import ERROR, OK, WARN, make_diagnostic_array
from offemma_msgs_py.image import ImageConversionError, use_opencv_threads
from offemma_msgs_py.image_wire import decode_image, encode_bad_frame, encode_image
from offemma_msgs_py.lifecycle_phase import LifecyclePhase
from offemma_msgs_py.parameters import parameter_descriptor
from offemma_msgs_py.qos import image_qos_keeping, input_qos
from offemma_msgs_py.qos_events import IncompatibleQos
from offemma_msgs_py.spin import spin_until_signalled
from offemma_msgs_py.types import rclpy_types

from .pipeline import PipelineConfig, SegmentationResult, VisualPromptPipeline
from .runtime_params import RUNTIME_PARAMETERS, RuntimeChange
from .segment_params import IMAGE_TRANSPORTS, PARAMETERS, Param, unknown_parameters
from .segment_worker import ORACLE_KEEP, SegmentWorker, WorkerSettings
from .stage1 import Stage1Error

NODE_NAME = 'segment_node'
DIAGNOSTIC_NAME = 'segment_node: VP-Block'
SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
__all__ = ['DIAGNOSTIC_NAME', 'NODE_NAME', 'ORACLE_KEEP', 'PARAMETERS', 'SegmentNode', 'main']


def _descriptor(name: str, param: Param) -> ParameterDescriptor:
    return parameter_descriptor(name, param.default, param.description, param.range,
                                read_only=name not in RUNTIME_PARAMETERS,
                                constraints=('one of: ' + ', '.join(param.choices)
                                             if param.choices else ''))


class SegmentNode(LifecycleNode):
    """Camera in, mask/overlay/labels out while active; diagnostics once a period."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        unknown = unknown_parameters(getattr(self, '_parameter_overrides', {}))
        if unknown:
            raise ValueError(f'{NODE_NAME} has no parameter(s) {", ".join(unknown)} '
                             f'(it has: {", ".join(PARAMETERS)})')
        for name, param in PARAMETERS.items():
            self.declare_parameter(name, param.default, _descriptor(name, param))
        self.types = rclpy_types()
        self.transport = str(self._param('image_transport'))
        self.opencv_threads = 0
        self._phase: LifecyclePhase[SegmentWorker] = LifecyclePhase()
        self._inputs: list[Any] = []   # the camera (and oracle) subscriptions, while active
        self.sub: Any = None
        # no default QoS event handlers on the outputs (as planner_node's): each would be a
        # waitable the executor adds to its wait set again at every wake-up
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        self._image_qos = image_qos_keeping(int(self._param('queue_size')))   # queued, kept
        self.pub_mask, self.pub_overlay, self.pub_labels = (
            self.create_publisher(Image, topic, self._image_qos, event_callbacks=quiet)
            for topic in (topics.SEGMENTATION_MASK, topics.SEGMENTATION_OVERLAY,
                          topics.SEGMENTATION_LABELS))
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10,
                                              event_callbacks=quiet)
        # the camera as resolved (namespace, -r remapping): <camera>/compressed follows it
        self.camera_topic = self.resolve_topic_name(str(self._param('image_topic')))
        if self.transport == 'compressed':
            self.camera_topic = topics.compressed_topic(self.camera_topic)
        self.qos_events = IncompatibleQos()
        self._change = RuntimeChange()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.diag_timer = self.create_timer(float(self._param('diagnostics.period_s')),
                                            self.publish_diagnostics)
        if bool(self._param('autostart')):
            if self.trigger_configure() != SUCCESS:
                raise ValueError(f'configure failed: {self._phase.failure}')
            self.trigger_activate()

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    @property
    def worker(self) -> SegmentWorker:
        assert self._phase.built is not None, 'segment_node is not configured'
        return self._phase.built

    # what tests and the status read: the worker's, once configured
    pipeline = property(lambda self: self.worker.pipeline)
    processed = property(lambda self: self.worker.processed)
    bad = property(lambda self: self.worker.bad)
    dropped = property(lambda self: self.worker.dropped)

    # -- lifecycle: configure loads, activate subscribes, deactivate stops, cleanup frees --

    def _build(self) -> SegmentWorker:
        params = {name: self._param(name) for name in PARAMETERS}
        if self.transport not in IMAGE_TRANSPORTS:
            raise ValueError(f'image_transport {self.transport!r} must be raw or compressed')
        self.opencv_threads = use_opencv_threads(int(params['opencv_threads']))
        pipeline = VisualPromptPipeline(PipelineConfig.from_params(params))
        self._warm_up(pipeline)
        return SegmentWorker(pipeline, int(params['queue_size']),
                             compressed=self.transport == 'compressed', types=self.types,
                             settings=self._worker_settings())

    def _worker_settings(self) -> WorkerSettings:
        return WorkerSettings(oracle=bool(self._param('oracle_labels_topic')),
                              oracle_wait_s=float(self._param('oracle_wait_s')),
                              warn_throttle_s=float(self._param('warn_throttle_s')))

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if not self._phase.configure(self._build):
            self.get_logger().error(f'configure failed: {self._phase.failure}')
            self.publish_diagnostics()
            return FAILURE
        self.worker.start(self._publish_result, self._frame_failed)
        return SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        # a camera publisher matched (or gone): reported at once, `input_publishers`; a
        # replay waits for it before its first frame. Incompatible-QoS events are counted.
        events = self.qos_events.callbacks(self.camera_topic,
                                           matched=lambda _i: self.publish_diagnostics())
        camera_qos = input_qos(self._image_qos, str(self._param('input_qos')))
        if self.transport == 'compressed':
            self.sub = self.create_subscription(CompressedImage, self.camera_topic,
                                                self._on_image, camera_qos,
                                                event_callbacks=events)
        else:   # raw bytes, decoded by image_wire in the worker: rclpy's copy costs more
            self.sub = self.create_subscription(Image, self.camera_topic, self._on_image,
                                                camera_qos, raw=True, event_callbacks=events)
        self._inputs = [self.sub]
        if oracle_topic := str(self._param('oracle_labels_topic')):
            self._inputs.append(self.create_subscription(Image, oracle_topic, self._on_oracle,
                                                         self._image_qos, raw=True))
        self.worker.active = True
        self._phase.activate()
        self.get_logger().info(
            f'segmenting {self.sub.topic_name} ({self.transport}); stage 1: '   # remapped name
            f'{self.pipeline.stage1_name}')
        return SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_input()
        self._phase.deactivate()
        return SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.stop()
        self._phase.cleanup()   # the pipeline (and its model) goes with the worker
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_input()
        self.stop()
        self._phase.shutdown()
        return SUCCESS

    def _stop_input(self) -> None:
        """No more frames in or out: subscriptions destroyed, the queued frames dropped."""
        if self._phase.built is not None:
            self.worker.active = False
        for subscription in self._inputs:
            self.destroy_subscription(subscription)
        self._inputs.clear()

    def _warm_up(self, pipeline: VisualPromptPipeline) -> None:
        """One synthetic frame before subscribing: the first camera frame is then as fast as
        the others. A failure here is logged, and the camera frames report their own."""
        try:
            seconds = pipeline.warm_up()
        except Exception as exc:  # noqa: BLE001 - the frames themselves will say what fails
            self.get_logger().warning(f'warm-up frame failed: {type(exc).__name__}: {exc}')
            return
        self.get_logger().debug(f'warm-up frame segmented in {seconds:.2f} s')

    # -- parameters: on-set checks the run-time ones, post-set applies them -------------

    def _check_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        current = self.worker.pipeline.config if self._phase.built is not None else None
        reason = self._change.check({p.name: p.value for p in parameters}, current)
        return SetParametersResult(successful=reason is None, reason=reason or '')

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        staged = self._change.take()
        if self._phase.built is None:
            return   # read at configure
        if staged is not None:
            self.worker.pipeline.config = staged   # the next frame reads it
        self.worker.settings = self._worker_settings()
        self.get_logger().info(f'parameters {", ".join(p.name for p in parameters)} changed')

    # -- frames -------------------------------------------------------------------------

    def _on_oracle(self, raw: bytes) -> None:
        try:
            self.worker.add_oracle(decode_image(raw, self.types))
        except ImageConversionError as exc:
            self.get_logger().warning(f'oracle labels: {exc}', throttle_duration_sec=5.0)

    def _on_image(self, msg: Any) -> None:
        self.worker.put(msg)

    def _publish_result(self, result: SegmentationResult, header: Any) -> None:
        # a full-size image costs milliseconds to serialise: only for topics someone reads
        for publisher, pixels, encoding in ((self.pub_mask, result.mask, 'rgb8'),
                                            (self.pub_overlay, result.overlay, 'rgb8'),
                                            (self.pub_labels, result.labels, 'mono8')):
            if publisher.get_subscription_count() > 0:
                publisher.publish(encode_image(pixels, encoding, header))

    def _frame_failed(self, message: str, msg: Any, warn: bool) -> None:
        self._pass_on_bad_frame(msg, message)
        if warn:
            self.get_logger().warning(f'{message} (bad frames so far: {self.bad}); '
                                      'passed on as a bad frame, waiting for the next one')
        self.publish_diagnostics()

    def _pass_on_bad_frame(self, msg: Any, message: str) -> None:
        """A bad-frame image on each output, stamped like the frame, saying why."""
        header = getattr(msg, 'header', None)
        if header is None or not self._phase.active:
            return
        marker = encode_bad_frame(header, f'{NODE_NAME}: {message}')
        for publisher in (self.pub_mask, self.pub_overlay, self.pub_labels):
            if publisher.get_subscription_count() > 0:
                publisher.publish(marker)

    # -- diagnostics ----------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The diagnostics entry: the lifecycle phase until active; then WARN while a bad
        frame was seen in the last period, ERROR while the camera is lost."""
        idle = self._phase.status(DIAGNOSTIC_NAME, self.get_name())
        if idle is not None:
            return idle
        worker = self.worker
        values = {'stage1_backend': worker.pipeline.stage1_name,
                  'image_transport': self.transport, 'input_topic': self.sub.topic_name,
                  'input_publishers': self.sub.get_publisher_count(),
                  'opencv_threads': self.opencv_threads,
                  'input_qos': self.sub.qos_profile.reliability.name.lower(),
                  **worker.snapshot()}
        if len(self._inputs) > 1:
            values['oracle_topic'] = self._inputs[1].topic_name
        age, timeout_s = worker.input_age_s(), float(self._param('input_timeout_s'))
        recent = max(1.0, 2.0 * self.diag_timer.timer_period_ns * 1e-9)
        if age is not None and 0 < timeout_s < age:
            level, message = ERROR, f'camera input lost: no frame for {age:.1f} s'
        elif time.monotonic() - worker.last_bad_time < recent:
            level, message = WARN, worker.last_error
        else:
            level, message = OK, f'segmenting; stage 1: {worker.pipeline.stage1_name}'
        return {'name': DIAGNOSTIC_NAME, 'level': level, 'message': message,
                'hardware_id': self.get_name(), 'values': values}

    def publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().to_msg()
        qos = self.qos_events.status(f'{NODE_NAME}: input QoS', self.get_name())
        self.pub_diag.publish(make_diagnostic_array(stamp, [self.status(), qos]))

    def stop(self) -> None:
        """Stop the worker (the frame in progress ends first); nothing when unconfigured."""
        if self._phase.built is not None:
            self.worker.active = False
            self.worker.stop()


def main(args: list[str] | None = None) -> int:
    """Entry point (`ros2 run offemma_segment segment_node`); exits 0 on SIGINT/SIGTERM
    (whenever it comes, a model load included), 1 with the reason when the configuration
    cannot work (bad parameter, missing weights)."""
    return spin_until_signalled(
        args, NODE_NAME, SegmentNode, close=SegmentNode.stop,
        startup_errors=(Stage1Error, ValueError, KeyError, OSError, ParameterException))


if __name__ == '__main__':
    raise SystemExit(main())
