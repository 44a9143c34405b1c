"""segment_node: the VP-Block as a ROS 2 node (a thin adapter around VisualPromptPipeline).

Subscribes to the front camera (sensor_msgs/Image, or CompressedImage with
image_transport:=compressed, on `<image_topic>/compressed` as image_transport names it) and
publishes, with the camera's header, the colour mask and the overlay (rgb8) and the label ids
(mono8) on offemma/segmentation/{mask,overlay,labels}.

Frames do not pile up: the subscription callback keeps the newest `queue_size` messages
(default 1: the newest frame only, a vehicle's behaviour), a worker thread segments them
oldest first, and a frame pushed out of the queue meanwhile is counted as dropped.
offemma-replay --in-flight K sets queue_size K, so that the K frames it sends ahead are all
segmented, in order, without waiting for each other. A frame that
cannot be decoded (or segmented) is logged (throttled), reported on /diagnostics, and passed
on as a bad-frame image with its header and the reason (offemma_msgs_py.image), so that the
planner answers that frame at once as `bad_image` instead of never.

A parameter this node does not have (a typo in a params file or `-p`) is refused at start,
as offemma-graph refuses the planner's.

With `oracle_labels_topic` set, ground-truth labels of each frame's stamp (a scenario bag's
obstacles, published by offemma-replay --oracle-labels) replace stage 1's classes where they
name one; a frame whose oracle labels do not come within `oracle_wait_s` is segmented on
its own and counted.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from sensor_msgs.msg import CompressedImage, Image

from offemma_msgs_py import topics
from offemma_msgs_py.diagnostics import ERROR, OK, WARN, make_diagnostic_array
from offemma_msgs_py.image import (
    ImageConversionError,
    compressed_to_rgb,
    image_to_numpy,
    image_to_rgb,
    use_opencv_threads,
)
from offemma_msgs_py.image_wire import decode_image, encode_bad_frame, encode_image
from offemma_msgs_py.parameters import parameter_descriptor
from offemma_msgs_py.qos import image_qos_keeping, input_qos
from offemma_msgs_py.qos_events import IncompatibleQos
from offemma_msgs_py.spin import spin_until_signalled
from offemma_msgs_py.types import rclpy_types

from .frame_queue import FrameQueue
from .pipeline import PipelineConfig, VisualPromptPipeline
from .segment_params import PARAMETERS, Param, unknown_parameters
from .stage1 import Stage1Error

NODE_NAME = 'segment_node'
DIAGNOSTIC_NAME = 'segment_node: VP-Block'
#: Oracle labels kept by stamp (the replay sends each just before its frame), at the least;
#: twice queue_size where that is more, for the frames waiting in the queue.
ORACLE_KEEP = 16


def _descriptor(name: str, param: Param) -> ParameterDescriptor:
    return parameter_descriptor(name, param.default, param.description, param.range,
                                read_only=True,
                                constraints=('one of: ' + ', '.join(param.choices)
                                             if param.choices else ''))


class SegmentNode(Node):
    """Camera in, mask/overlay/labels out; the newest queue_size frames, oldest first;
    diagnostics once a period."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        unknown = unknown_parameters(getattr(self, '_parameter_overrides', {}))
        if unknown:
            raise ValueError(f'{NODE_NAME} has no parameter(s) {", ".join(unknown)} '
                             f'(it has: {", ".join(PARAMETERS)})')
        for name, param in PARAMETERS.items():
            self.declare_parameter(name, param.default, _descriptor(name, param))
        params = {name: self.get_parameter(name).value for name in PARAMETERS}
        transport = str(params['image_transport'])
        if transport not in ('raw', 'compressed'):
            raise ValueError(f'image_transport {transport!r} must be raw or compressed')
        self.opencv_threads = use_opencv_threads(int(params['opencv_threads']))
        self.pipeline = VisualPromptPipeline(PipelineConfig.from_params(params))
        self._warm_up()
        self.types = rclpy_types()
        self.warn_throttle_s = float(params['warn_throttle_s'])

        self._lock = threading.Condition()
        self._frames = FrameQueue(int(params['queue_size']))
        self._stopping = False
        self.processed = 0
        self.bad = 0
        self.last_latency_ms: float | None = None
        self.last_error = ''
        self._last_bad_time = float('-inf')
        self._last_warn_time = float('-inf')
        self._oracle: dict[tuple[int, int], Any] = {}
        self.oracle_used = 0
        self.oracle_missing = 0
        self.oracle_wait_s = float(params['oracle_wait_s'])

        # no default QoS event handlers on the outputs (as planner_node's): each would be a
        # waitable the executor adds to its wait set again at every wake-up
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        image_qos = image_qos_keeping(self._frames.capacity)   # frames queued, and outputs, kept
        self.pub_mask = self.create_publisher(Image, topics.SEGMENTATION_MASK, image_qos,
                                              event_callbacks=quiet)
        self.pub_overlay = self.create_publisher(Image, topics.SEGMENTATION_OVERLAY, image_qos,
                                                 event_callbacks=quiet)
        self.pub_labels = self.create_publisher(Image, topics.SEGMENTATION_LABELS, image_qos,
                                                event_callbacks=quiet)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10,
                                              event_callbacks=quiet)
        # the camera as resolved (namespace, -r remapping): <camera>/compressed follows it
        topic = self.resolve_topic_name(str(params['image_topic']))
        if transport == 'compressed':
            topic = topics.compressed_topic(topic)
        # a camera publisher matched (or gone): reported at once, `input_publishers`; a
        # replay waits for it before its first frame, which a reader that has not matched
        # the writer yet would drop. Incompatible-QoS events are counted for /diagnostics.
        self.qos_events = IncompatibleQos()
        events = self.qos_events.callbacks(topic, matched=lambda _i: self.publish_diagnostics())
        camera_qos = input_qos(image_qos, str(params['input_qos']))
        self.input_timeout_s = float(params['input_timeout_s'])
        self._last_frame_time: float | None = None
        if transport == 'compressed':
            self.sub = self.create_subscription(CompressedImage, topic, self._on_image,
                                                camera_qos, event_callbacks=events)
        else:   # raw bytes, decoded by image_wire in the worker: rclpy's copy costs more
            self.sub = self.create_subscription(Image, topic, self._on_image, camera_qos,
                                                raw=True, event_callbacks=events)
        self.transport = transport
        oracle_topic = str(params['oracle_labels_topic'])
        self.oracle_sub = self.create_subscription(
            Image, oracle_topic, self._on_oracle, image_qos, raw=True) if oracle_topic else None
        self._compressed = transport == 'compressed'
        self.diag_timer = self.create_timer(float(params['diagnostics_period_s']),
                                            self.publish_diagnostics)
        self.worker = threading.Thread(target=self._work, name='segment_worker', daemon=True)
        self.worker.start()
        self.get_logger().info(
            f'segmenting {self.sub.topic_name} ({transport}); stage 1: '   # remapped name
            f'{self.pipeline.stage1_name}')

    def _warm_up(self) -> None:
        """One synthetic frame before subscribing: the first camera frame is then as fast as
        the others. A failure here is logged, and the camera frames report their own."""
        try:
            seconds = self.pipeline.warm_up()
        except Exception as exc:  # noqa: BLE001 - the frames themselves will say what fails
            self.get_logger().warning(f'warm-up frame failed: {type(exc).__name__}: {exc}')
            return
        self.get_logger().debug(f'warm-up frame segmented in {seconds:.2f} s')

    def _on_oracle(self, raw: bytes) -> None:
        try:
            msg = decode_image(raw, self.types)
        except ImageConversionError as exc:
            self.get_logger().warning(f'oracle labels: {exc}', throttle_duration_sec=5.0)
            return
        with self._lock:
            self._oracle[(int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))] = msg
            while len(self._oracle) > max(ORACLE_KEEP, 2 * self._frames.capacity):
                self._oracle.pop(next(iter(self._oracle)))
            self._lock.notify_all()

    def _oracle_for(self, header: Any) -> Any:
        """The oracle labels of this stamp (waiting up to oracle_wait_s), as HxW ids; None
        without an oracle topic or when they do not come."""
        if self.oracle_sub is None:
            return None
        key = (int(header.stamp.sec), int(header.stamp.nanosec))
        deadline = time.monotonic() + self.oracle_wait_s
        with self._lock:
            while key not in self._oracle and not self._stopping:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.oracle_missing += 1
                    return None
                self._lock.wait(remaining)
            msg = self._oracle.pop(key, None)
        if msg is None:
            return None
        labels = image_to_numpy(msg)
        if labels.ndim != 2:
            raise ValueError(f'oracle labels must be mono8, got {msg.encoding}')
        with self._lock:
            self.oracle_used += 1
        return labels

    @property
    def dropped(self) -> int:
        """Frames pushed out of the queue before the worker took them."""
        return self._frames.dropped

    def _on_image(self, msg: Any) -> None:
        self._last_frame_time = time.monotonic()
        self._frames.put(msg)

    def _work(self) -> None:
        while (received := self._frames.get()) is not None:
            try:   # raw bytes: decoded first, so that a failure below has the frame's header
                msg = received if self._compressed else decode_image(received, self.types)
            except ImageConversionError as exc:
                self._report_bad(f'bad camera frame: {exc}', None)
                continue
            try:
                self._process(msg)
            except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the worker
                self._report_bad(f'segmentation failed: {type(exc).__name__}: {exc}', msg)

    def _process(self, msg: Any) -> None:
        start = time.perf_counter()
        try:
            rgb = compressed_to_rgb(msg) if self._compressed else image_to_rgb(msg)
        except (ImageConversionError, ValueError, TypeError) as exc:
            self._report_bad(f'bad camera frame: {exc}', msg)
            return
        oracle = self._oracle_for(msg.header)
        result = (self.pipeline.segment(rgb) if oracle is None
                  else self.pipeline.segment(rgb, oracle_labels=oracle))
        header = msg.header
        # a full-size image costs milliseconds to serialise: only for topics someone reads
        for publisher, pixels, encoding in ((self.pub_mask, result.mask, 'rgb8'),
                                            (self.pub_overlay, result.overlay, 'rgb8'),
                                            (self.pub_labels, result.labels, 'mono8')):
            if publisher.get_subscription_count() > 0:
                publisher.publish(encode_image(pixels, encoding, header))
        with self._lock:
            self.processed += 1
            self.last_latency_ms = (time.perf_counter() - start) * 1000.0

    def _report_bad(self, message: str, msg: Any) -> None:
        self._pass_on_bad_frame(msg, message)
        now = time.monotonic()
        with self._lock:
            self.bad += 1
            self.last_error = message
            self._last_bad_time = now
            warn = now - self._last_warn_time >= self.warn_throttle_s
            if warn:
                self._last_warn_time = now
        if warn:
            self.get_logger().warning(f'{message} (bad frames so far: {self.bad}); '
                                      'passed on as a bad frame, waiting for the next one')
        self.publish_diagnostics()

    def _pass_on_bad_frame(self, msg: Any, message: str) -> None:
        """A bad-frame image on each output, stamped like the frame, saying why."""
        header = getattr(msg, 'header', None)
        if header is None:
            return
        marker = encode_bad_frame(header, f'{NODE_NAME}: {message}')
        for publisher in (self.pub_mask, self.pub_overlay, self.pub_labels):
            if publisher.get_subscription_count() > 0:
                publisher.publish(marker)

    def status(self) -> dict[str, Any]:
        """The diagnostics entry: WARN while a bad frame was seen in the last period."""
        with self._lock:
            recent_bad = time.monotonic() - self._last_bad_time < max(
                1.0, 2.0 * self.diag_timer.timer_period_ns * 1e-9)
            latency = ('' if self.last_latency_ms is None else f'{self.last_latency_ms:.1f}')
            age = (None if self._last_frame_time is None
                   else time.monotonic() - self._last_frame_time)
            input_age = 'never' if age is None else f'{age:.3f}'
            values = {
                'stage1_backend': self.pipeline.stage1_name,
                'image_transport': self.transport,
                'input_topic': self.sub.topic_name,
                'input_publishers': self.sub.get_publisher_count(),
                'frames_processed': self.processed,
                'frames_dropped': self.dropped,
                'queue_size': self._frames.capacity,
                'frames_queued': len(self._frames),
                'opencv_threads': self.opencv_threads,
                'frames_bad': self.bad,
                'last_latency_ms': latency,
                'last_error': self.last_error,
                'input_age_s': input_age,
                'input_qos': self.sub.qos_profile.reliability.name.lower(),
            }
            if self.oracle_sub is not None:
                values.update({'oracle_topic': self.oracle_sub.topic_name,
                               'oracle_frames': self.oracle_used,
                               'oracle_missing': self.oracle_missing})
        if age is not None and 0 < self.input_timeout_s < age:
            level, message = ERROR, f'camera input lost: no frame for {age:.1f} s'
        elif recent_bad:
            level, message = WARN, self.last_error
        else:
            level, message = OK, f'segmenting; stage 1: {self.pipeline.stage1_name}'
        return {'name': DIAGNOSTIC_NAME, 'level': level, 'message': message,
                'hardware_id': self.get_name(), 'values': values}

    def publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().to_msg()
        qos = self.qos_events.status(f'{NODE_NAME}: input QoS', self.get_name())
        self.pub_diag.publish(make_diagnostic_array(stamp, [self.status(), qos]))

    def stop(self) -> None:
        with self._lock:
            self._stopping = True
            self._lock.notify_all()
        self._frames.close()
        self.worker.join(timeout=10.0)


def main(args: list[str] | None = None) -> int:
    """Entry point (`ros2 run offemma_segment segment_node`); exits 0 on SIGINT/SIGTERM, 1 with
    the reason when the configuration cannot work (bad parameter, missing weights)."""
    return spin_until_signalled(
        args, NODE_NAME, SegmentNode, close=SegmentNode.stop,
        startup_errors=(Stage1Error, ValueError, KeyError, OSError, ParameterException))


if __name__ == '__main__':
    raise SystemExit(main())
