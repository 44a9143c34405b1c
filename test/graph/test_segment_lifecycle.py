"""segment_node as a lifecycle node over real DDS, driven through lifecycle_msgs' ChangeState
and GetState services as a lifecycle manager (or `ros2 lifecycle set`) does: labels only
while active, the camera subscribed only then, run-time parameters, a failed configure;
offemma-graph --no-autostart for both nodes; Ctrl-C during a slow configure of either node."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

import pytest

from offemma_msgs_py.service_calls import call_repeatable, change_state

from .conftest import (
    Collector,
    GraphProcess,
    RosProbe,
    diag_status,
    diag_values,
    make_image,
    wait_for_future,
    wait_until,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

WIDTH, HEIGHT = 160, 100
#: What "ends within" means for Ctrl-C during a configure (issue 24).
STOP_WITHIN_S = 5.0


class NodeProcess:
    """One node as a child process, its output lines kept."""

    def __init__(self, command: list[str]) -> None:
        self.lines: list[str] = []
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        text=True, env={**os.environ, 'PYTHONUNBUFFERED': '1'})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            sys.stderr.write(f'| {line}')
            self.lines.append(line.rstrip())

    def wait_for_line(self, needle: str, timeout: float = 60.0) -> None:
        assert wait_until(lambda: any(needle in line for line in self.lines), timeout), \
            f'no line with {needle!r}:\n' + '\n'.join(self.lines[-30:])

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            return -9


class Lifecycle:
    """A node's lifecycle services, as a lifecycle manager calls them (a lost reply asked
    again, see offemma_msgs_py.service_calls)."""

    def __init__(self, probe: RosProbe, node: str) -> None:
        from lifecycle_msgs.srv import ChangeState, GetState

        self._change = probe.node.create_client(ChangeState, f'{node}/change_state')
        self._get = probe.node.create_client(GetState, f'{node}/get_state')
        self._types = ChangeState, GetState

    def _request(self, transition: str) -> Any:
        from lifecycle_msgs.msg import Transition

        assert self._change.wait_for_service(timeout_sec=60.0)
        request = self._types[0].Request()
        request.transition = Transition(
            id=getattr(Transition, f'TRANSITION_{transition.upper()}'))
        return request

    def set_async(self, transition: str) -> Any:
        """Ask once, not waiting for the reply (a configure the test interrupts)."""
        return self._change.call_async(self._request(transition))

    def set(self, transition: str, timeout: float = 60.0) -> bool:
        made = change_state(self._get, self._change, self._types[1].Request(),
                            self._request(transition), wait=wait_for_future, timeout_s=timeout)
        assert made is not None, f'no answer to {transition}'
        return made

    def state(self) -> str:
        assert self._get.wait_for_service(timeout_sec=60.0)
        return str(result_of(self._get, self._types[1].Request()).current_state.label)


def result_of(client: Any, request: Any, timeout: float = 20.0) -> Any:
    answer = call_repeatable(client, request, wait=wait_for_future, timeout_s=timeout)
    assert answer is not None, 'no answer from the service'
    return answer


def segment_command(*ros_args: str) -> list[str]:
    return [sys.executable, '-m', 'offemma_segment.segment_node', '--ros-args', *ros_args]


def labels_between(labels: Collector, low: int, high: int) -> list[int]:
    with labels.cond:
        return [m.header.stamp.sec for m in labels.messages if low <= m.header.stamp.sec < high]


def send_frames(camera: Any, first: int, count: int) -> None:
    for stamp in range(first, first + count):
        camera.publish(make_image(float(stamp), WIDTH, HEIGHT))
        time.sleep(0.1)


@pytest.fixture(scope='module')
def probe() -> Any:
    ros = RosProbe('segment_lifecycle_probe')
    yield ros
    ros.close()


def test_labels_are_published_only_while_active(probe: RosProbe) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from sensor_msgs.msg import Image

    from offemma_msgs_py.qos import IMAGE_QOS

    node = NodeProcess(segment_command('-p', 'autostart:=false', '-p', 'image_topic:=/lc/camera',
                                       '-p', 'diagnostics.period_s:=0.2', '-r', '__ns:=/lc'))
    try:
        labels = probe.collect(Image, '/lc/offemma/segmentation/labels', IMAGE_QOS)
        diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 50)
        camera = probe.publisher(Image, '/lc/camera', IMAGE_QOS)
        lifecycle = Lifecycle(probe, '/lc/segment_node')
        assert lifecycle.state() == 'unconfigured'
        diagnostics.wait_for(lambda a: (s := diag_status(a, 'VP-Block')) is not None and
                             diag_values(s).get('lifecycle_state') == 'unconfigured')
        assert camera.get_subscription_count() == 0
        assert lifecycle.set('configure') and lifecycle.state() == 'inactive'
        send_frames(camera, 100, 5)
        assert camera.get_subscription_count() == 0   # subscribed at activate only

        assert lifecycle.set('activate') and lifecycle.state() == 'active'
        node.wait_for_line('segmenting /lc/camera (raw)', 10.0)
        probe.wait_matched(camera, labels)
        assert wait_until(lambda: bool(send_frames(camera, 200, 3) or
                                       labels_between(labels, 200, 203)), 30.0)

        parameters = probe.node.create_client(SetParameters, '/lc/segment_node/set_parameters')
        assert parameters.wait_for_service(timeout_sec=20.0)

        def set_parameter(name: str, value: ParameterValue) -> Any:
            request = SetParameters.Request(parameters=[Parameter(name=name, value=value)])
            return result_of(parameters, request).results[0]

        alpha = set_parameter('overlay.alpha', ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=0.9))
        assert alpha.successful, alpha.reason
        too_much = set_parameter('overlay.alpha', ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=1.5))
        assert not too_much.successful
        topic = set_parameter('image_topic', ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value='/elsewhere'))
        assert not topic.successful and 'read-only' in topic.reason
        send_frames(camera, 250, 2)   # still segmented with the new alpha
        assert wait_until(lambda: bool(labels_between(labels, 250, 252)), 20.0)

        assert lifecycle.set('deactivate') and lifecycle.state() == 'inactive'
        assert wait_until(lambda: camera.get_subscription_count() == 0, 10.0)
        send_frames(camera, 300, 5)
        time.sleep(1.0)
        assert labels_between(labels, 300, 400) == []

        assert lifecycle.set('cleanup') and lifecycle.state() == 'unconfigured'
        assert lifecycle.set('configure') and lifecycle.set('activate')   # again, a new model
        probe.wait_matched(camera)
        assert wait_until(lambda: bool(send_frames(camera, 400, 3) or
                                       labels_between(labels, 400, 403)), 30.0)
        assert labels_between(labels, 100, 200) == []
    finally:
        code = node.stop()
    assert code == 0, '\n'.join(node.lines[-20:])


def test_a_failed_configure_leaves_it_unconfigured_with_the_reason(probe: RosProbe) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    node = NodeProcess(segment_command(
        '-p', 'autostart:=false', '-p', 'stage1.backend:=torchscript',
        '-p', 'stage1.weights:=/no/such/model.pt', '-r', '__ns:=/lcfail'))
    try:
        diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 50)
        lifecycle = Lifecycle(probe, '/lcfail/segment_node')
        assert not lifecycle.set('configure')
        assert lifecycle.state() == 'unconfigured'
        node.wait_for_line('configure failed: Stage1Error', 10.0)
        status = diagnostics.wait_for(lambda a: (s := diag_status(a, 'VP-Block')) is not None
                                      and 'configure failed' in s.message)
        assert 'model.pt' in diag_status(status, 'VP-Block').message
    finally:
        code = node.stop()
    assert code == 0, '\n'.join(node.lines[-20:])


def test_no_autostart_leaves_both_nodes_for_a_lifecycle_manager(probe: RosProbe) -> None:
    graph = GraphProcess(['--backend', 'kinematic', '--no-autostart', '--namespace', 'lcgraph'])
    try:
        graph.wait_ready()
        for name in ('segment_node', 'planner_node'):
            graph.wait_for_line(f'{name} is unconfigured (autostart false)', timeout=5)
        lifecycle = Lifecycle(probe, '/lcgraph/segment_node')
        assert lifecycle.state() == 'unconfigured'
        assert lifecycle.set('configure') and lifecycle.set('activate')
        graph.wait_for_line('segmenting /pylon_camera_node/image_raw', timeout=10)
        assert graph.stop(signal.SIGINT) == 0, '\n'.join(graph.lines[-20:])
    finally:
        graph.kill()


# A configure made slow in the node's own process: the model load (the pipeline for
# segment_node, the planner's SharedState for planner_node) replaced by one that takes a
# minute in Python, as a large checkpoint read tensor by tensor does.
SLOW_CONFIGURE = '''
import sys, time
import {module} as node
def slow_load(*args, **kwargs):
    print('slow model load started', flush=True)
    time.sleep(60.0)
node.{loader} = slow_load
sys.exit(node.main(sys.argv))
'''
NODES = {'segment_node': ('offemma_segment.segment_node', 'VisualPromptPipeline', ()),
         'planner_node': ('offemma_planner.node.planner_node', 'SharedState',
                          ('-p', 'backend:=kinematic', '-p', 'visual_prompt:=raw'))}


@pytest.mark.parametrize('autostart', [True, False], ids=['autostart', 'managed'])
@pytest.mark.parametrize('name', sorted(NODES))
def test_ctrl_c_during_a_slow_configure_ends_the_node(probe: RosProbe, name: str,
                                                      autostart: bool) -> None:
    module, loader, extra = NODES[name]
    namespace = f'/slow_{name}_{int(autostart)}'
    script = SLOW_CONFIGURE.format(module=module, loader=loader)
    node = NodeProcess([sys.executable, '-c', script, '--ros-args', *extra,
                        '-p', f'autostart:={str(autostart).lower()}', '-r', f'__ns:={namespace}'])
    try:
        if not autostart:   # a lifecycle manager asks; the node loads in its executor
            Lifecycle(probe, f'{namespace}/{name}').set_async('configure')
        node.wait_for_line('slow model load started')
        start = time.monotonic()
        code = node.stop(signal.SIGINT, timeout=STOP_WITHIN_S)
        took = time.monotonic() - start
    finally:
        node.stop(signal.SIGKILL)
    assert code == 0 and took < STOP_WITHIN_S, (code, took, '\n'.join(node.lines[-20:]))
    assert not any('Traceback' in line for line in node.lines), '\n'.join(node.lines)
