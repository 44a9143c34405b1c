"""planner_node: pairs the visual prompt with odometry, plans on a worker thread, publishes.

A thin ROS adapter around offemma_planner.planner.Planner:

- subscribes to the image the `visual_prompt` parameter names (overlay or mask from the
  segment node, the camera for raw; for none it still subscribes to the camera and plans
  on the camera's stamps, sending the model no image) and to odometry, kept in a bounded
  OdometryBuffer;
- a worker thread, never the executor thread, plans the newest frame once odometry covers
  its stamp (waiting up to history.wait_s), so subscriptions, parameter services and
  diagnostics keep running during a multi-second VLM call; frames that a newer one
  replaced while waiting are skipped and counted;
- publishes the fused nav_msgs/Path (stamped with the image stamp, in base_frame), the
  chains as a MarkerArray, a reasoning record for every frame it handles (planned, failed
  or skipped: trajectory null and `failure` says why), and /diagnostics once a second;
- resets its buffers when time jumps back (/clock with use_sim_time, or input stamps);
- rebuilds the planner when a parameter is set at run time (refusing values the planner
  rejects; topic parameters are read-only).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from offemma_msgs_py import (
    encode_reasoning,
    image_to_rgb,
    odometry_to_ego_state,
    rclpy_types,
    stamp_to_sec,
    topics,
    trajectory_to_path,
)
from offemma_msgs_py.diagnostics import OK, STALE, WARN, make_diagnostic_array
from offemma_msgs_py.parameters import parameter_descriptor
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS
from offemma_msgs_py.spin import spin_until_signalled

from .backends import make_backend
from .history import EgoHistory, OdometryBuffer
from .node_params import (
    READ_ONLY_PARAMETERS,
    needs_new_backend,
    planner_node_parameters,
)
from .planner import Planner, PlanResult
from .planner_config import (
    PLANNER_PARAMETERS,
    ROS_OWN_PARAMETERS,
    ParameterSpec,
    PlannerConfig,
)

NODE_NAME = 'planner_node'
READY_MESSAGE = 'planner_node ready'

#: After /clock jumps back, messages stamped ahead of the new clock are taken for
#: stragglers of the previous run for this long (s, wall time).
STRAGGLER_WINDOW_S = 2.0

# /clock as rclpy's own time source subscribes to it.
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)

_PLANNER_PARAMETER_NAMES = frozenset(spec.name for spec in PLANNER_PARAMETERS)

_CHAIN_COLOURS = ((0.9, 0.3, 0.1), (0.1, 0.6, 0.9), (0.2, 0.8, 0.2), (0.9, 0.8, 0.1),
                  (0.7, 0.3, 0.9), (0.1, 0.9, 0.8), (0.9, 0.4, 0.7), (0.5, 0.5, 0.5))


@dataclass
class Frame:
    """A received image waiting to be planned."""

    msg: Any
    stamp: float
    received: float      # time.monotonic() at receipt
    epoch: int           # the time-jump epoch it belongs to


def _newest(stamp: float, newest: float | None) -> float:
    """The newer of a stamp and the newest one so far (None: none yet)."""
    return stamp if newest is None else max(stamp, newest)


def _descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    read_only = spec.name in READ_ONLY_PARAMETERS
    return parameter_descriptor(
        spec.name, spec.default, spec.description, spec.range, read_only=read_only,
        constraints='fixed at start-up (subscriptions depend on it)' if read_only else '')


class PlannerNode(Node):
    """The OFF-EMMA planner node; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._types = rclpy_types()
        self._declare_parameters()
        config = PlannerConfig.from_params(self._planner_params())
        self._planner = Planner(config, make_backend(config))
        self._retired: list[Planner] = []

        self._cond = threading.Condition()
        self._stopping = False
        self._pending: Frame | None = None
        self._epoch = 0
        self._odometry = OdometryBuffer(config.history_buffer_s)
        self._newest_odom_stamp: float | None = None
        self._newest_image_stamp: float | None = None
        self._newest_clock: float | None = None
        self._stragglers_until = 0.0
        self._last_published_stamp: float | None = None
        self._odom_rx: float | None = None
        self._image_rx: float | None = None
        self._counts: Counter[str] = Counter()
        self._skip_reasons: Counter[str] = Counter()
        self._chains_total = 0
        self._chains_failed = 0
        self._last_latency_ms: float | None = None
        self._last_failure: str | None = None
        self._last_plan_error = False
        self._busy_since: float | None = None

        self._path_pub = self.create_publisher(Path, topics.PLANNER_PATH, PLAN_QOS)
        self._chains_pub = self.create_publisher(MarkerArray, topics.PLANNER_CHAINS, PLAN_QOS)
        self._reasoning_pub = self.create_publisher(String, topics.PLANNER_REASONING, PLAN_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)

        self.add_on_set_parameters_callback(self._on_set_parameters)

        prompt = config.visual_prompt
        self._image_topic = (self.get_parameter('image_topic').value
                             if prompt in ('raw', 'none') else topics.VISUAL_PROMPT_TOPICS[prompt])
        self._worker = threading.Thread(target=self._work, name='planner-worker', daemon=True)
        self._worker.start()
        # Subscriptions last: a publisher that waits for a matched subscriber then knows
        # the backend is loaded and frames will be planned.
        self.create_subscription(Odometry, config.odometry_topic, self._on_odometry,
                                 ODOMETRY_QOS)
        self.create_subscription(Image, self._image_topic, self._on_image, IMAGE_QOS)
        if self.get_parameter('use_sim_time').value:
            self.create_subscription(Clock, topics.CLOCK, self._on_clock, CLOCK_QOS)
        # Wall-clock (steady) timer: diagnostics go on while a replay pauses sim time.
        self._diag_timer = self.create_timer(
            float(self.get_parameter('diagnostics.period_s').value), self._publish_diagnostics,
            clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'{READY_MESSAGE}: backend {self._planner.backend.name} '
            f'({self._planner.backend.model}), method {config.method}, '
            f'{self._planner.samples} chain(s), image {self.resolve_topic_name(self._image_topic)}'
            f' (visual_prompt {prompt}), odometry '
            f'{self.resolve_topic_name(config.odometry_topic)}')

    # -- parameters -------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        overrides = getattr(self, '_parameter_overrides', {})
        specs = planner_node_parameters()
        known = {spec.name for spec in specs}
        for spec in specs:
            override = overrides.get(spec.name)
            if (override is not None and isinstance(spec.default, float)
                    and override.type_ == Parameter.Type.INTEGER):
                # A params file that says `wait_s: 1` means 1.0; ROS would refuse it.
                overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE,
                                                 float(override.value))
            self.declare_parameter(spec.name, spec.default, _descriptor(spec))
        unknown = sorted(set(overrides) - known - ROS_OWN_PARAMETERS)
        if unknown:
            self.get_logger().warning(f'ignoring unknown parameter(s): {", ".join(unknown)}')

    def _planner_params(self, changes: dict[str, Any] | None = None) -> dict[str, Any]:
        params = {spec.name: self.get_parameter(spec.name).value for spec in PLANNER_PARAMETERS}
        params.update(changes or {})
        return params

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Rebuild the planner for the new values, or refuse them with the reason."""
        changes = {p.name: p.value for p in parameters if p.name in _PLANNER_PARAMETER_NAMES}
        if not changes:
            return SetParametersResult(successful=True)
        current = self._planner_params()
        changed = {name for name, value in changes.items() if current.get(name) != value}
        if not changed:
            return SetParametersResult(successful=True)
        backend = None
        try:
            config = PlannerConfig.from_params({**current, **changes})
            backend = make_backend(config) if needs_new_backend(changed) else None
            planner = Planner(config, backend if backend is not None else self._planner.backend)
        except Exception as exc:  # noqa: BLE001 - any failure refuses the change
            if backend is not None:
                with contextlib.suppress(Exception):
                    backend.close()
            return SetParametersResult(successful=False, reason=f'{type(exc).__name__}: {exc}')
        with self._cond:
            if backend is not None:
                self._retired.append(self._planner)
            self._planner = planner
        self.get_logger().info(f'parameters {", ".join(sorted(changed))} changed: planner '
                               f'rebuilt{" with a new backend" if backend else ""}')
        return SetParametersResult(successful=True)

    # -- inputs -----------------------------------------------------------------------

    def _tolerance(self) -> float:
        return float(self.get_parameter('time_jump.tolerance_s').value)

    def _jumped_back(self, stamp: float, newest: float | None) -> bool:
        """Whether a stamp lies more than the tolerance behind the newest one so far."""
        return newest is not None and stamp < newest - self._tolerance()

    def _reset_locked(self, why: str) -> None:
        """Time went back: forget odometry, the pending frame and every stamp seen."""
        self._odometry.reset()
        if self._pending is not None:
            self._skip_reasons['time_jump'] += 1
            self._counts['skipped'] += 1
            self._pending = None
        self._newest_odom_stamp = self._newest_image_stamp = self._newest_clock = None
        self._last_published_stamp = None
        self._epoch += 1
        self._counts['time_jumps'] += 1
        self._cond.notify_all()
        self.get_logger().warning(f'time jumped back ({why}): odometry buffer and pending '
                                  'frame dropped')

    def _is_straggler(self, stamp: float) -> bool:
        """A message of the run before /clock jumped back, delivered after the jump (other
        topics race /clock): its stamp lies ahead of the new clock. Dropped, and counted,
        for a short while after the jump, instead of being taken for a second jump."""
        if (self._newest_clock is None or time.monotonic() > self._stragglers_until
                or stamp <= self._newest_clock + self._tolerance()):
            return False
        self._counts['stragglers_dropped'] += 1
        return True

    def _on_clock(self, msg: Clock) -> None:
        now = stamp_to_sec(msg.clock)
        with self._cond:
            if self._jumped_back(now, self._newest_clock):
                self._reset_locked(f'/clock {self._newest_clock:.3f} -> {now:.3f}')
                self._stragglers_until = time.monotonic() + STRAGGLER_WINDOW_S
            self._newest_clock = _newest(now, self._newest_clock)

    def _on_odometry(self, msg: Odometry) -> None:
        try:
            state = odometry_to_ego_state(msg)
        except ValueError as exc:
            with self._cond:
                self._counts['odometry_rejected'] += 1
            self.get_logger().warning(f'odometry rejected: {exc}', throttle_duration_sec=5.0)
            return
        with self._cond:
            self._odom_rx = time.monotonic()
            if self._is_straggler(state.stamp):
                return
            newest = self._newest_odom_stamp
            if self._jumped_back(state.stamp, newest):
                self._reset_locked(f'odometry stamp {newest:.3f} -> {state.stamp:.3f}')
            if not self._odometry.add(state):
                self._counts['odometry_rejected'] += 1
            self._newest_odom_stamp = _newest(state.stamp, self._newest_odom_stamp)
            self._cond.notify_all()

    def _on_image(self, msg: Image) -> None:
        stamp = stamp_to_sec(msg.header.stamp)
        superseded: Frame | None = None
        with self._cond:
            self._image_rx = time.monotonic()
            self._counts['frames_received'] += 1
            if self._is_straggler(stamp):
                return
            newest = self._newest_image_stamp
            if self._jumped_back(stamp, newest):
                self._reset_locked(f'image stamp {newest:.3f} -> {stamp:.3f}')
            self._newest_image_stamp = _newest(stamp, self._newest_image_stamp)
            superseded = self._pending
            self._pending = Frame(msg, stamp, time.monotonic(), self._epoch)
            self._cond.notify_all()
        if superseded is not None:
            self._skip(superseded, 'superseded', 'a newer frame arrived before it was planned')

    # -- planning (worker thread) -----------------------------------------------------

    def _work(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stopping:
                    self._cond.wait()
                if self._stopping:
                    return
                frame = self._pending
                assert frame is not None
                deadline = frame.received + self._planner.config.history_wait_s
                while (not self._stopping and self._pending is frame
                       and not self._odometry.covers(frame.stamp)):
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        break
                    self._cond.wait(remaining)
                if self._stopping:
                    return
                if self._pending is not frame:
                    continue  # superseded (recorded by _on_image) or dropped by a reset
                self._pending = None
                planner = self._planner
                history = self._history_locked(frame.stamp, planner.config)
                retired, self._retired = self._retired, []
                self._busy_since = time.monotonic()
            for old in retired:
                self._close_planner(old)
            try:
                self._handle(frame, history, planner)
            except Exception as exc:  # noqa: BLE001 - the worker must survive anything
                with self._cond:
                    self._counts['plan_exceptions'] += 1
                self.get_logger().error(f'planning frame {frame.stamp:.3f} failed: '
                                        f'{type(exc).__name__}: {exc}')
                self._publish_record(frame, self._empty_record(
                    frame.stamp, planner, f'exception: {type(exc).__name__}: {exc}'))
            finally:
                self._busy_since = None

    def _history_locked(self, stamp: float, cfg: PlannerConfig) -> EgoHistory | tuple[str, str]:
        """The ego history at a frame stamp from the buffered odometry (only the states of
        its window are read), or why there is none: a skip reason and its detail."""
        latest = self._odometry.latest_stamp
        if latest is None:
            return 'no_odometry', 'no odometry received yet'
        if not self._odometry.covers(stamp):
            return 'odometry_behind', (f'odometry ends at {latest:.3f}, before the frame stamp '
                                       f'{stamp:.3f} (waited {cfg.history_wait_s:.2f} s)')
        try:
            return self._odometry.history(stamp, cfg.history_step_s, cfg.history_steps,
                                          cfg.history_min_speed_mps)
        except ValueError as exc:
            return 'no_history', str(exc)

    def _handle(self, frame: Frame, history: EgoHistory | tuple[str, str],
                planner: Planner) -> None:
        cfg = planner.config
        if isinstance(history, tuple):
            reason, detail = history
            self._skip(frame, reason, detail, planner)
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
        extra = {'history': {'times': list(history.times), 'speeds': list(history.speeds),
                             'curvatures': list(history.curvatures),
                             'complete': history.complete},
                 'node': {'latency_ms': latency_ms,
                          'wait_ms': (time.monotonic() - frame.received) * 1e3 - latency_ms,
                          'visual_prompt': cfg.visual_prompt}}
        with self._cond:
            if frame.epoch != self._epoch:
                # Planned on a timeline that has since restarted: its stamp may be reused by
                # the new one, so nothing about it is published.
                self._counts['discarded_after_time_jump'] += 1
                return
            stale = (self._last_published_stamp is not None
                     and frame.stamp <= self._last_published_stamp)
            if stale:
                self._counts['stale'] += 1
            else:
                if result.trajectory is not None:
                    self._last_published_stamp = frame.stamp
                self._account(result, latency_ms)
        record = result.to_record(cfg.base_frame)
        record.update(extra)
        if stale:
            record['trajectory'] = None
            record['failure'] = 'stale: a plan for a newer frame was already published'
        else:
            self._publish_plan(result, frame, cfg.base_frame, cfg.horizon_dt_s)
        self._publish_record(frame, record)

    def _account(self, result: PlanResult, latency_ms: float) -> None:
        self._last_latency_ms = latency_ms
        self._chains_total += len(result.chains)
        self._chains_failed += sum(1 for c in result.chains if c.failure)
        self._last_failure = result.failure
        if result.trajectory is not None:
            self._counts['planned'] += 1
            self._last_plan_error = False
        else:
            self._counts['failed'] += 1
            self._last_plan_error = True
            if str(result.failure).startswith('backend_error'):
                self._counts['backend_errors'] += 1
            self.get_logger().warning(f'frame {result.stamp:.3f}: {result.failure}',
                                      throttle_duration_sec=2.0)

    def _empty_record(self, stamp: float, planner: Planner | None,
                      failure: str) -> dict[str, Any]:
        planner = planner or self._planner
        record = planner.not_planned(stamp, failure).to_record(planner.config.base_frame)
        record['node'] = {'visual_prompt': planner.config.visual_prompt}
        return record

    def _skip(self, frame: Frame, reason: str, detail: str,
              planner: Planner | None = None) -> None:
        with self._cond:
            if frame.epoch != self._epoch:
                return
            self._counts['skipped'] += 1
            self._skip_reasons[reason] += 1
        self._publish_record(frame, self._empty_record(frame.stamp, planner,
                                                       f'skipped_{reason}: {detail}'))

    def _fail(self, frame: Frame, planner: Planner, failure: str) -> None:
        with self._cond:
            self._counts['failed'] += 1
            self._last_failure = failure
            self._last_plan_error = True
        self.get_logger().warning(f'frame {frame.stamp:.3f}: {failure}',
                                  throttle_duration_sec=2.0)
        self._publish_record(frame, self._empty_record(frame.stamp, planner, failure))

    # -- outputs ----------------------------------------------------------------------

    def _publish_record(self, frame: Frame, record: dict[str, Any]) -> None:
        with contextlib.suppress(Exception):  # context shut down while stopping
            self._reasoning_pub.publish(String(data=encode_reasoning(record)))

    def _publish_plan(self, result: PlanResult, frame: Frame, base_frame: str,
                      dt: float) -> None:
        header_stamp = frame.msg.header.stamp
        if result.trajectory is not None:
            path = trajectory_to_path(self._types, result.trajectory, frame.stamp, base_frame,
                                      dt)
            path.header.stamp = header_stamp   # exactly the image stamp, no float round trip
            self._path_pub.publish(path)
        header = self._types.Header(stamp=header_stamp, frame_id=base_frame)
        markers = MarkerArray()
        markers.markers.append(Marker(header=header, action=Marker.DELETEALL, ns='chains'))
        for chain in result.chains:
            if chain.trajectory is None:
                continue
            marker = Marker(header=header, ns='chains', id=int(chain.index),
                            type=Marker.LINE_STRIP, action=Marker.ADD)
            marker.pose.orientation.w = 1.0
            marker.scale.x = 0.08 if chain.kept else 0.04
            r, g, b = _CHAIN_COLOURS[chain.index % len(_CHAIN_COLOURS)]
            marker.color.r, marker.color.g, marker.color.b = r, g, b
            marker.color.a = 0.9 if chain.kept else 0.4
            marker.points = [self._types.Point(x=0.0, y=0.0, z=0.0)] + [
                self._types.Point(x=float(x), y=float(y), z=0.0) for x, y in chain.trajectory]
            markers.markers.append(marker)
        with contextlib.suppress(Exception):
            self._chains_pub.publish(markers)

    def _input_status(self, label: str, topic: str, received: float | None,
                      newest_stamp: float | None, ages: tuple[float, float]) -> dict[str, Any]:
        """An input's diagnostic status; ages: the WARN and STALE ages (s)."""
        warn_s, stale_s = ages
        age = None if received is None else time.monotonic() - received
        if age is None:
            level, message = STALE, 'no message received yet'
        elif age > stale_s:
            level, message = STALE, f'no message for {age:.1f} s'
        elif age > warn_s:
            level, message = WARN, f'last message {age:.1f} s ago'
        else:
            level, message = OK, 'receiving'
        return {'name': f'{self.get_name()}: {label} input', 'level': level,
                'message': message, 'hardware_id': self.resolve_topic_name(topic),
                'values': {'age_s': 'never' if age is None else f'{age:.3f}',
                           'newest_stamp': '' if newest_stamp is None else f'{newest_stamp:.3f}'}}

    def _publish_diagnostics(self) -> None:
        ages = (float(self.get_parameter('diagnostics.warn_age_s').value),
                float(self.get_parameter('diagnostics.stale_age_s').value))
        with self._cond:
            counts = dict(self._counts)
            skips = dict(self._skip_reasons)
            planner = self._planner
            rate = (self._chains_failed / self._chains_total) if self._chains_total else 0.0
            busy = (time.monotonic() - self._busy_since) if self._busy_since else 0.0
            odom = self._input_status('odometry', planner.config.odometry_topic, self._odom_rx,
                                      self._newest_odom_stamp, ages)
            image = self._input_status('image', self._image_topic, self._image_rx,
                                       self._newest_image_stamp, ages)
            last_failure, plan_error = self._last_failure, self._last_plan_error
            latency = self._last_latency_ms
        values = {
            'backend': planner.backend.name, 'model': planner.backend.model,
            'method': planner.config.method, 'samples': planner.samples,
            'visual_prompt': planner.config.visual_prompt,
            'last_latency_ms': '' if latency is None else f'{latency:.1f}',
            'parse_failure_rate': f'{rate:.3f}',
            'frames_received': counts.get('frames_received', 0),
            'frames_planned': counts.get('planned', 0),
            'frames_failed': counts.get('failed', 0),
            'frames_skipped': counts.get('skipped', 0),
            'backend_errors': counts.get('backend_errors', 0),
            'plan_exceptions': counts.get('plan_exceptions', 0),
            'time_jumps': counts.get('time_jumps', 0),
            'frames_stale': counts.get('stale', 0),
            'discarded_after_time_jump': counts.get('discarded_after_time_jump', 0),
            'stragglers_dropped': counts.get('stragglers_dropped', 0),
            'odometry_rejected': counts.get('odometry_rejected', 0),
            'planning_for_s': f'{busy:.1f}',
            'last_failure': last_failure or '',
        }
        values.update({f'skipped_{reason}': n for reason, n in sorted(skips.items())})
        level = WARN if plan_error else OK
        message = (f'last frame failed: {last_failure}' if plan_error
                   else 'planning' if busy else 'idle')
        planner_status = {'name': f'{self.get_name()}: planner', 'level': level,
                          'message': message[:200], 'hardware_id': planner.backend.name,
                          'values': values}
        array = make_diagnostic_array(self.get_clock().now().to_msg(),
                                      [planner_status, odom, image])
        with contextlib.suppress(Exception):
            self._diag_pub.publish(array)

    # -- shutdown ---------------------------------------------------------------------

    def _close_planner(self, planner: Planner) -> None:
        try:
            planner.close()
        except Exception as exc:  # noqa: BLE001 - closing must not stop anything
            self.get_logger().warning(f'closing backend {planner.backend.name}: {exc}')

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the worker (waiting up to timeout_s for a plan in flight) and the backends."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        self._worker.join(timeout=timeout_s)
        if not self._worker.is_alive():
            for planner in [*self._retired, self._planner]:
                self._close_planner(planner)


def main(args: list[str] | None = None) -> int:
    """`ros2 run offemma_planner planner_node`; exit 0 on SIGINT/SIGTERM (whenever it comes,
    even while a model loads), 1 when the node cannot start (bad parameter, missing model)."""
    return spin_until_signalled(args, NODE_NAME, PlannerNode, close=PlannerNode.close)


if __name__ == '__main__':
    import sys

    sys.exit(main())
