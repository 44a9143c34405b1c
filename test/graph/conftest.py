"""Multi-process graph tests: offemma-graph as a subprocess, this process as the vehicle.

A `RosProbe` is this process's own rclpy context with a node spinning on a background
thread; it publishes camera images, odometry and /clock like the vehicle stack or the
replay tool would, and collects what the graph answers. `GraphProcess` runs
`python -m offemma_planner.launcher.graph ...` and keeps every line it prints.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from offemma_msgs_py import decode_reasoning, sec_to_sec_nanosec, stamp_to_sec
from offemma_msgs_py.service_calls import call_repeatable
from offemma_planner.launcher.graph import READY_LINE

START_TIMEOUT_S = 60.0
WAIT_S = 20.0


class GraphProcess:
    """offemma-graph as a child process; its output lines are kept in `lines`."""

    def __init__(self, args: list[str]) -> None:
        self.args = args
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.process = subprocess.Popen(
            [sys.executable, '-m', 'offemma_planner.launcher.graph', *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env={**os.environ, 'PYTHONUNBUFFERED': '1', 'OFFEMMA_GRAPH_STOP_GRACE_S': '5'})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for raw in iter(self.process.stdout.readline, b''):
            line = raw.decode('utf-8', 'replace').rstrip()
            sys.stderr.write(f'| {line}\n')
            with self._cond:
                self.lines.append(line)
                self._cond.notify_all()

    def wait_for_line(self, needle: str, timeout: float = START_TIMEOUT_S) -> str:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    if needle in line:
                        return line
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self.process.poll() is not None and not
                                      self._reader.is_alive()):
                    raise AssertionError(f'no line containing {needle!r} from offemma-graph '
                                         f'(rc {self.process.poll()}); output:\n'
                                         + '\n'.join(self.lines[-40:]))
                self._cond.wait(min(remaining, 0.2))

    def wait_ready(self) -> None:
        self.wait_for_line(READY_LINE)

    def child_pid(self, node: str) -> int:
        line = self.wait_for_line(f'started {node} (pid ')
        return int(line.rsplit('(pid ', 1)[1].rstrip(')'))

    def stop(self, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            return self.process.wait(timeout=timeout)
        finally:
            self.kill()

    def kill(self) -> None:
        """Teardown: make sure the launcher and its nodes are gone."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)
        self._reader.join(timeout=5)
        for line in self.lines:
            if '(pid ' in line and 'started' in line:
                pid = int(line.rsplit('(pid ', 1)[1].rstrip(')'))
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def serve_graph(args: list[str]) -> Iterator[GraphProcess]:
    """The body of a module's graph fixture: offemma-graph started with args and ready;
    afterwards stopped, which it must survive with status 0."""
    process = GraphProcess(args)
    try:
        process.wait_ready()
        yield process
    finally:
        rc = process.stop()   # kills what is left, as kill() does
    assert rc == 0, '\n'.join(process.lines[-30:])


class Collector:
    """Messages of one subscription, with waiting."""

    def __init__(self) -> None:
        self.messages: list[Any] = []
        self.cond = threading.Condition()
        self.subscription: Any = None

    def __call__(self, msg: Any) -> None:
        with self.cond:
            self.messages.append(msg)
            self.cond.notify_all()

    def wait_for(self, predicate: Callable[[Any], bool], timeout: float = WAIT_S,
                 what: str = 'message') -> Any:
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                for msg in self.messages:
                    if predicate(msg):
                        return msg
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f'timed out waiting for {what} '
                                         f'({len(self.messages)} messages received)')
                self.cond.wait(min(remaining, 0.2))

    def clear(self) -> None:
        with self.cond:
            self.messages.clear()


class RosProbe:
    """This test process's side of the graph: publishers and collectors on one node."""

    def __init__(self, name: str = 'graph_test_probe') -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:
                if not self.context.ok():
                    return
                raise

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        return self.node.create_publisher(msg_type, topic, qos)

    def collect(self, msg_type: Any, topic: str, qos: Any) -> Collector:
        collector = Collector()
        collector.subscription = self.node.create_subscription(msg_type, topic, collector, qos)
        return collector

    @staticmethod
    def wait_matched(*endpoints: Any, timeout: float = START_TIMEOUT_S,
                     settle_s: float = 0.3) -> None:
        """Until every publisher has a matched subscriber and every collector a matched
        publisher, then a short settle: DDS matches the two sides of an endpoint pair
        separately, and a volatile sample written before the writer side matched is lost."""
        deadline = time.monotonic() + timeout
        for endpoint in endpoints:
            if isinstance(endpoint, Collector):
                count, name = endpoint.subscription.get_publisher_count, 'publisher'
                topic = endpoint.subscription.topic_name
            else:
                count, name, topic = endpoint.get_subscription_count, 'subscriber', \
                    endpoint.topic_name
            while count() < 1:
                if time.monotonic() > deadline:
                    raise AssertionError(f'no {name} matched {topic}')
                time.sleep(0.05)
        time.sleep(settle_s)

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = WAIT_S) -> Any:
        """The reply of service `name` to a request that is safe to repeat, asked again
        after a lost reply (offemma_msgs_py.service_calls)."""
        client = self.node.create_client(srv_type, name)
        try:
            assert client.wait_for_service(timeout_sec=timeout), f'{name} not available'
            answer = call_repeatable(client, request, timeout_s=timeout,
                                     wait=wait_for_future)
            assert answer is not None, f'{name} did not answer'
            return answer
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.context.try_shutdown()
        self._thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=1)
        self.node.destroy_node()


def wait_until(done: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        time.sleep(0.05)
    return done()


def wait_for_future(future: Any, seconds: float) -> bool:
    """service_calls' wait while the probe's thread spins."""
    return wait_until(future.done, seconds)


def set_stamp(header: Any, stamp: float) -> None:
    header.stamp.sec, header.stamp.nanosec = sec_to_sec_nanosec(stamp)


def image_message(pixels: np.ndarray, stamp: float, encoding: str) -> Any:
    """A sensor_msgs/Image of an (H, W) or (H, W, C) uint8 array, frame 'camera'."""
    from sensor_msgs.msg import Image

    height, width = pixels.shape[:2]
    channels = pixels.shape[2] if pixels.ndim == 3 else 1
    msg = Image(height=height, width=width, encoding=encoding, is_bigendian=0,
                step=width * channels)
    msg.data = np.ascontiguousarray(pixels).tobytes()
    msg.header.frame_id = 'camera'
    set_stamp(msg.header, stamp)
    return msg


def make_image(stamp: float, width: int = 480, height: int = 300,
               encoding: str = 'rgb8') -> Any:
    rng = np.random.default_rng(int(stamp * 1000) % 2**32)
    return image_message(rng.integers(0, 256, (height, width, 3), dtype=np.uint8), stamp,
                         encoding)


def odometry_track(start: float, end: float, speed: float, yaw_rate: float,
                   rate_hz: float = 10.0) -> list[Any]:
    """Odometry of a constant-speed, constant-yaw-rate drive, consistent pose and twist."""
    from nav_msgs.msg import Odometry

    messages = []
    n = round((end - start) * rate_hz)
    for i in range(n + 1):
        t = start + i / rate_hz
        dt = t - start
        yaw = yaw_rate * dt
        if abs(yaw_rate) > 1e-9:
            x = speed / yaw_rate * math.sin(yaw)
            y = speed / yaw_rate * (1 - math.cos(yaw))
        else:
            x, y = speed * dt, 0.0
        msg = Odometry()
        msg.header.frame_id = 'odom'
        msg.child_frame_id = 'base_link'
        set_stamp(msg.header, t)
        msg.pose.pose.position.x = x
        msg.pose.pose.position.y = y
        msg.pose.pose.orientation.z = math.sin(yaw / 2)
        msg.pose.pose.orientation.w = math.cos(yaw / 2)
        msg.twist.twist.linear.x = speed
        msg.twist.twist.angular.z = yaw_rate
        messages.append(msg)
    return messages


def plan_until_answered(camera: Any, odom: Any, first_stamp: float,
                        *wanted: tuple[Collector, Callable[[Any], float | None]],
                        speed: float = 1.0, yaw_rate: float = 0.0, clock: Any = None,
                        step_s: float = 0.25, period_s: float = 3.0,
                        tries: int = 8) -> tuple[float, list[Any]]:
    """Odometry, then a camera frame at first_stamp, and a newer frame every period_s until
    the graph has answered one frame on every wanted collector (each with a function giving
    the stamp a message answers, or None). Returns that stamp and the answers.

    The first frame is normally the one answered. The later ones cover what waiting for
    matched endpoints cannot see: whether the graph's own writers have matched this
    process's readers yet (a volatile answer written before that is lost)."""
    last = first_stamp + (tries - 1) * step_s
    if clock is not None:
        clock.publish(clock_at(last))
    for msg in odometry_track(first_stamp - 6.0, last + 0.5, speed, yaw_rate):
        odom.publish(msg)
    sent: list[float] = []

    def answer_to(collector: Collector, stamp_fn: Callable[[Any], float | None],
                  stamp: float) -> Any:
        with collector.cond:
            return next((m for m in collector.messages if (a := stamp_fn(m)) is not None
                         and abs(a - stamp) < 1e-6), None)

    for _ in range(tries):
        sent.append(first_stamp + len(sent) * step_s)
        camera.publish(make_image(sent[-1]))
        try_until = time.monotonic() + period_s
        while time.monotonic() < try_until:
            for stamp in sent:
                answers = [answer_to(c, fn, stamp) for c, fn in wanted]
                if all(a is not None for a in answers):
                    return stamp, answers
            time.sleep(0.05)
    raise AssertionError(f'no answer to {tries} camera frames from {first_stamp} s: '
                         + ', '.join(f'{len(c.messages)} messages' for c, _ in wanted))


def record_stamp(msg: Any) -> float | None:
    """The stamp a reasoning record answers."""
    return float(decode_reasoning(msg.data)['stamp'])


def planned_record_stamp(msg: Any) -> float | None:
    """The stamp a reasoning record answers with a plan (no failure)."""
    record = decode_reasoning(msg.data)
    return None if record['failure'] is not None else float(record['stamp'])


def header_stamp(msg: Any) -> float:
    return stamp_to_sec(msg.header.stamp)


def clock_at(seconds: float) -> Any:
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec_to_sec_nanosec(seconds)
    return msg


def stamp_of(msg: Any) -> tuple[int, int]:
    return int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)


def diag_status(array: Any, suffix: str) -> Any | None:
    for status in array.status:
        if status.name.endswith(suffix):
            return status
    return None


def diag_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def level_of(status: Any) -> int:
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


@pytest.fixture(scope='module')
def probe() -> Iterator[RosProbe]:
    ros = RosProbe()
    try:
        yield ros
    finally:
        ros.close()
