"""segment_node over real DDS: a separate process, camera frames in, mask/overlay/labels out."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CompressedImage, Image

from offemma_msgs_py.config import load_node_params
from offemma_msgs_py.image import bad_frame_reason, image_to_numpy, numpy_to_image
from offemma_msgs_py.legend import load_legend
from offemma_msgs_py.qos import IMAGE_QOS
from offemma_msgs_py.types import rclpy_types

from .conftest import make_scene

pytestmark = [pytest.mark.ros, pytest.mark.slow]


SCRIPT = Path(sys.executable).with_name('segment_node')
WIDTH, HEIGHT = 320, 200


def node_command(*ros_args: str) -> list[str]:
    base = [str(SCRIPT)] if SCRIPT.exists() else [sys.executable, '-m',
                                                   'offemma_segment.segment_node']
    return [*base, '--ros-args', *ros_args]


def start_node(*ros_args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(node_command(*ros_args), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=dict(os.environ))


def stop_node(proc: subprocess.Popen[str], sig: int = signal.SIGINT) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        return -9, out
    return proc.returncode, out


@dataclass
class Probe:
    """The test's side of the graph: a node, its executor and what it has received."""

    node: Any
    executor: Any
    received: dict[str, list[Any]] = field(default_factory=dict)

    def listen(self, name: str, msg_type: Any, topic: str, qos: Any = IMAGE_QOS) -> None:
        self.received[name] = []
        self.node.create_subscription(msg_type, topic, self.received[name].append, qos)

    def spin_until(self, done: Callable[[], bool], timeout: float,
                   every: Callable[[], None] | None = None, period: float = 0.5) -> bool:
        deadline = time.monotonic() + timeout
        next_call = 0.0
        while time.monotonic() < deadline:
            if every is not None and time.monotonic() >= next_call:
                every()
                next_call = time.monotonic() + period
            self.executor.spin_once(timeout_sec=0.05)
            if done():
                return True
        return False


@pytest.fixture
def probe() -> Iterator[Probe]:
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('segment_node_test_probe', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield Probe(node=node, executor=executor)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def header(sec: int, frame_id: str = 'pylon_camera') -> Any:
    from std_msgs.msg import Header

    msg = Header(frame_id=frame_id)
    msg.stamp.sec = sec
    msg.stamp.nanosec = 123_000_000
    return msg


def raw_image(sec: int, rgb: np.ndarray, encoding: str = 'rgb8') -> Image:
    if encoding == 'rgb8':
        data = rgb
    elif encoding == 'bayer_rggb8':
        data = np.zeros(rgb.shape[:2], dtype=np.uint8)  # R G / G B mosaic of the scene
        data[0::2, 0::2] = rgb[0::2, 0::2, 0]
        data[0::2, 1::2] = rgb[0::2, 1::2, 1]
        data[1::2, 0::2] = rgb[1::2, 0::2, 1]
        data[1::2, 1::2] = rgb[1::2, 1::2, 2]
    else:
        raise ValueError(encoding)
    return numpy_to_image(rclpy_types(), data, encoding, header(sec))


def stamps(msgs: list[Any]) -> set[tuple[int, str]]:
    return {(m.header.stamp.sec, m.header.frame_id) for m in msgs}


def outputs_for(probe: Probe, sec: int, prefix: str = '') -> bool:
    key = (sec, 'pylon_camera')
    return all(key in stamps(probe.received[f'{prefix}{name}'])
               for name in ('mask', 'overlay', 'labels'))


def warned(probe: Probe, text: str, name: str = 'diag') -> bool:
    return any(status.level == b'\x01' and text in status.message
               for array in probe.received[name] for status in array.status
               if status.name.startswith('segment_node'))


def check_outputs(probe: Probe, sec: int, prefix: str = '') -> None:
    legend = load_legend('legend.yaml')
    mask = next(m for m in probe.received[f'{prefix}mask'] if m.header.stamp.sec == sec)
    labels = next(m for m in probe.received[f'{prefix}labels'] if m.header.stamp.sec == sec)
    overlay = next(m for m in probe.received[f'{prefix}overlay'] if m.header.stamp.sec == sec)
    assert (mask.encoding, overlay.encoding, labels.encoding) == ('rgb8', 'rgb8', 'mono8')
    assert mask.header.stamp.nanosec == 123_000_000
    assert (labels.width, labels.height) == (WIDTH, HEIGHT)
    ids = image_to_numpy(labels)
    rgb = image_to_numpy(mask)
    assert np.array_equal(rgb, legend.colorize(ids))
    names = {legend.by_id(int(i)).name for i in np.unique(ids)}
    assert {'sky', 'grass', 'dirt_mud'} <= names


def test_raw_and_bayer_frames_then_bad_frames(probe: Probe) -> None:
    params_file = Path(__file__).resolve().parents[2] / 'config' / 'offemma.params.yaml'
    proc = start_node('--params-file', str(params_file), '-p', 'diagnostics.period_s:=0.5',
                      '-p', 'warn_throttle_s:=0.0')
    try:
        for name in ('mask', 'overlay', 'labels'):
            probe.listen(name, Image, f'/offemma/segmentation/{name}')
        probe.listen('diag', DiagnosticArray, '/diagnostics', 50)
        camera = probe.node.create_publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
        scene = make_scene(WIDTH, HEIGHT).rgb

        def send(msg: Image) -> Callable[[], None]:
            return lambda: camera.publish(msg)

        assert probe.spin_until(lambda: outputs_for(probe, 10), 30.0,
                                send(raw_image(10, scene))), 'no output for an rgb8 frame'
        check_outputs(probe, 10)
        assert probe.spin_until(lambda: outputs_for(probe, 11), 10.0,
                                send(raw_image(11, scene, 'bayer_rggb8')))
        check_outputs(probe, 11)

        # diagnostics: backend honest, counters present
        assert probe.spin_until(lambda: any(
            kv.key == 'frames_processed' and int(kv.value) >= 2
            for a in probe.received['diag'] for s in a.status for kv in s.values), 5.0)
        values = {kv.key: kv.value for a in probe.received['diag'] for s in a.status
                  for kv in s.values}
        assert values['stage1_backend'] == 'builtin heuristic (no trained weights)'
        assert {'frames_dropped', 'frames_bad', 'last_latency_ms'} <= set(values)

        unknown = raw_image(12, scene)
        unknown.encoding = 'yuv_weird'
        truncated = raw_image(13, scene)
        truncated.data = truncated.data[: len(truncated.data) // 2]
        empty = Image(header=header(14), height=0, width=0, encoding='rgb8', step=0)
        for bad, text in ((unknown, 'unsupported image encoding'),
                          (truncated, 'truncated image data'), (empty, 'zero size')):
            assert probe.spin_until(lambda text=text: warned(probe, text), 10.0, send(bad)), text
            assert proc.poll() is None, 'the node died on a bad frame'
        assert probe.spin_until(lambda: outputs_for(probe, 15), 10.0,
                                send(raw_image(15, scene))), 'no output after bad frames'
        check_outputs(probe, 15)
        for sec in (12, 13, 14):   # a bad frame is passed on as a bad-frame image, no pixels
            assert probe.spin_until(lambda sec=sec: outputs_for(probe, sec), 5.0), sec
            assert all(bad_frame_reason(m) for name in ('mask', 'overlay', 'labels')
                       for m in probe.received[name] if m.header.stamp.sec == sec), sec
    finally:
        code, out = stop_node(proc, signal.SIGINT)
    assert code == 0, out
    assert 'builtin heuristic (no trained weights)' in out
    assert 'unsupported image encoding' in out  # the warning reached the log


def test_compressed_transport_in_a_namespace(probe: Probe) -> None:
    proc = start_node('-p', 'image_transport:=compressed', '-p', 'image_topic:=/test_cam/image',
                      '-p', 'diagnostics.period_s:=0.5', '-r', '__ns:=/cam2')
    try:
        for name in ('mask', 'overlay', 'labels'):
            probe.listen(f'c_{name}', Image, f'/cam2/offemma/segmentation/{name}')
        probe.listen('c_diag', DiagnosticArray, '/diagnostics', 50)
        camera = probe.node.create_publisher(CompressedImage, '/test_cam/image/compressed',
                                             IMAGE_QOS)
        scene = make_scene(WIDTH, HEIGHT).rgb
        ok, jpeg = cv2.imencode('.jpg', cv2.cvtColor(scene, cv2.COLOR_RGB2BGR),
                                [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok

        def compressed(sec: int, data: bytes) -> CompressedImage:
            return CompressedImage(header=header(sec), format='jpeg', data=data)

        def send(msg: CompressedImage) -> Callable[[], None]:
            return lambda: camera.publish(msg)

        assert probe.spin_until(lambda: outputs_for(probe, 20, 'c_'), 30.0,
                                send(compressed(20, jpeg.tobytes())))
        check_outputs(probe, 20, 'c_')
        broken = compressed(21, b'\xff\xd8\xff\xe0' + b'\x00' * 64)
        assert probe.spin_until(lambda: warned(probe, 'does not decode', 'c_diag'), 10.0,
                                send(broken))
        assert probe.spin_until(lambda: warned(probe, 'no data', 'c_diag'), 10.0,
                                send(compressed(22, b'')))
        assert proc.poll() is None
        assert probe.spin_until(lambda: outputs_for(probe, 23, 'c_'), 10.0,
                                send(compressed(23, jpeg.tobytes())))
    finally:
        code, out = stop_node(proc, signal.SIGTERM)
    assert code == 0, out


@pytest.mark.parametrize(('ros_args', 'expected'), [
    (('-p', 'stage1.backend:=segformer', '-p', 'stage1.weights:=/nonexistent/segformer'),
     ('stage1.weights', '/nonexistent/segformer')),
    (('-p', 'stage2.clusters:=99'), ('stage2.clusters', 'out of range')),
    (('-p', 'image_transport:=theora'), ('image_transport', 'theora')),
])
def test_bad_configuration_fails_at_start_with_a_clear_error(
        ros_args: tuple[str, ...], expected: tuple[str, ...]) -> None:
    proc = start_node(*ros_args)
    try:
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out
    assert 'cannot start' in out
    for text in expected:
        assert text in out


def test_declared_defaults_equal_the_params_file() -> None:
    from offemma_segment.segment_node import PARAMETERS

    params = load_node_params('segment_node')
    assert set(params) == set(PARAMETERS)
    for name, param in PARAMETERS.items():
        assert params[name] == param.default, name
        assert type(params[name]) is type(param.default), name
        assert param.description


def test_network_backend_is_named_in_diagnostics(probe: Probe, tmp_path: Path) -> None:
    """With a TorchScript stage 1 the node answers frames and says which network it runs."""
    import torch

    class Ground(torch.nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            logits = torch.zeros(x.shape[0], 4, x.shape[2], x.shape[3])
            logits[:, 1] = 1.0  # everything traversable: stage 2 names the surfaces
            return logits

    weights = tmp_path / 'ground.pt'
    torch.jit.script(Ground()).save(str(weights))
    proc = start_node('-p', 'stage1.backend:=torchscript', '-p', f'stage1.weights:={weights}',
                      '-p', 'stage1.class_map:=groups', '-p', 'stage1.input_width:=64',
                      '-p', 'stage1.input_height:=64', '-p', 'diagnostics.period_s:=0.5',
                      '-r', '__ns:=/net')
    try:
        probe.listen('n_labels', Image, '/net/offemma/segmentation/labels')
        probe.listen('n_diag', DiagnosticArray, '/diagnostics', 50)
        camera = probe.node.create_publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
        frame = raw_image(30, make_scene(WIDTH, HEIGHT).rgb)
        assert probe.spin_until(lambda: (30, 'pylon_camera') in stamps(
            probe.received['n_labels']), 60.0, lambda: camera.publish(frame))
        assert probe.spin_until(lambda: any(
            kv.key == 'stage1_backend' for a in probe.received['n_diag'] for s in a.status
            for kv in s.values), 5.0)
        backends = {kv.value for a in probe.received['n_diag'] for s in a.status
                    for kv in s.values if kv.key == 'stage1_backend'}
        assert any(b.startswith('torchscript ground.pt') for b in backends), backends
        labels = next(m for m in probe.received['n_labels'] if m.header.stamp.sec == 30)
        ids = set(image_to_numpy(labels).ravel().tolist())
        legend = load_legend('legend.yaml')
        assert legend.by_name('sky').id not in ids  # the network, not the heuristic, decided
        assert legend.by_name('grass').id in ids
    finally:
        code, out = stop_node(proc, signal.SIGINT)
    assert code == 0, out


@pytest.mark.parametrize(('queue_size', 'dropped', 'segmented_next'),
                         [(1, 3, [50]), (3, 1, [30, 40, 50])])
def test_slow_frames_are_dropped_beyond_the_queue(queue_size: int, dropped: int,
                                                  segmented_next: list[int]) -> None:
    """While the worker is busy, new frames wait in a queue of queue_size (1: the pending one
    is overwritten); a frame pushed out counts as dropped, and those left are segmented
    oldest first."""
    import threading

    from rclpy.parameter import Parameter

    from offemma_segment.segment_node import SegmentNode

    context = rclpy.Context()
    rclpy.init(context=context)
    node = SegmentNode(context=context, parameter_overrides=[
        Parameter('queue_size', value=queue_size)])
    try:
        seen: list[int] = []
        release = threading.Event()
        real_segment = node.pipeline.segment

        def slow_segment(rgb: np.ndarray) -> Any:
            seen.append(int(rgb[0, 0, 0]))
            release.wait(10.0)
            return real_segment(rgb)

        node.pipeline.segment = slow_segment  # type: ignore[method-assign]
        frames = [serialize_message(raw_image(40 + i, np.full((8, 8, 3), 10 * (i + 1),
                                                              dtype=np.uint8)))
                  for i in range(5)]   # the camera subscription takes raw CDR bytes
        node._on_image(frames[0])
        deadline = time.monotonic() + 5.0
        while not seen and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen == [10]  # the worker holds frame 0
        for frame in frames[1:]:
            node._on_image(frame)
        assert node.dropped == dropped  # the oldest waiting ones were pushed out
        assert node.status()['values']['frames_queued'] == min(4, queue_size)
        release.set()
        expected = 1 + len(segmented_next)
        deadline = time.monotonic() + 5.0
        while node.processed < expected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert seen == [10, *segmented_next] and node.processed == expected
        status = node.status()
        assert status['values']['frames_dropped'] == dropped
        assert status['values']['queue_size'] == queue_size
        assert status['values']['stage1_backend'] == 'builtin heuristic (no trained weights)'
        assert status['level'] == 0
    finally:
        release.set()
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('opencv_threads', [None, 0, 2])
def test_opencv_threads_are_set_at_start_and_reported(opencv_threads: int | None) -> None:
    """One OpenCV thread unless the parameter says otherwise (0: OpenCV's own default), in
    the process and in the diagnostics."""
    import cv2
    from rclpy.parameter import Parameter

    from offemma_segment.segment_node import SegmentNode

    before = cv2.getNumThreads()
    cv2.setNumThreads(-1)
    default = cv2.getNumThreads()
    context = rclpy.Context()
    rclpy.init(context=context)
    overrides = [] if opencv_threads is None else [Parameter('opencv_threads',
                                                             value=opencv_threads)]
    node = SegmentNode(context=context, parameter_overrides=overrides)
    try:
        expected = {None: 1, 0: default, 2: 2}[opencv_threads]
        assert cv2.getNumThreads() == expected
        assert node.status()['values']['opencv_threads'] == expected
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        cv2.setNumThreads(before)


def test_a_frame_whose_segmentation_fails_is_passed_on_with_its_header() -> None:
    """The planner answers such a frame at once: the bad-frame image carries its stamp."""
    from offemma_segment.segment_node import SegmentNode

    context = rclpy.Context()
    rclpy.init(context=context)
    node = SegmentNode(context=context)
    try:
        passed_on: list[Any] = []
        node._pass_on_bad_frame = (  # type: ignore[method-assign]
            lambda msg, message: passed_on.append((msg, message)))

        def broken_segment(rgb: np.ndarray) -> Any:
            raise RuntimeError('stage 1 exploded')

        node.pipeline.segment = broken_segment  # type: ignore[method-assign]
        node._on_image(serialize_message(raw_image(41, np.zeros((8, 8, 3), dtype=np.uint8))))
        deadline = time.monotonic() + 5.0
        while not passed_on and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(passed_on) == 1
        msg, message = passed_on[0]
        assert msg.header.stamp.sec == 41
        assert 'segmentation failed: RuntimeError: stage 1 exploded' in message
        assert node.bad == 1
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)



def test_the_node_warms_up_before_it_subscribes_and_survives_a_failed_warm_up(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The warm-up segments a frame (the pipeline's first conversion is done by then); one
    that raises is a warning, and the node still starts and segments camera frames."""
    from offemma_segment.pipeline import PipelineConfig, VisualPromptPipeline
    from offemma_segment.segment_node import SegmentNode

    pipeline = VisualPromptPipeline(PipelineConfig())
    calls: list[tuple[int, ...]] = []
    real_segment = pipeline.segment

    def counted(rgb: np.ndarray, **kwargs: Any) -> Any:
        calls.append(rgb.shape)
        return real_segment(rgb, **kwargs)

    pipeline.segment = counted  # type: ignore[method-assign]
    assert pipeline.warm_up() > 0.0 and calls == [(400, 640, 3)]

    def broken(self: VisualPromptPipeline, *args: Any, **kwargs: Any) -> float:
        raise RuntimeError('no kernels for this device')

    monkeypatch.setattr(VisualPromptPipeline, 'warm_up', broken)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = SegmentNode(context=context)
    try:
        node._on_image(serialize_message(raw_image(7, np.full((8, 8, 3), 90, np.uint8))))
        deadline = time.monotonic() + 5.0
        while node.processed < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert node.processed == 1 and node.bad == 0
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_matched_camera_publisher_is_reported_at_once(probe: Probe) -> None:
    """`input_publishers` counts the camera publishers the node's reader has matched, and a
    match is reported on /diagnostics at once, not at the next period (here 60 s): a replay
    waits for it before its first frame."""
    proc = start_node('-p', 'diagnostics.period_s:=60.0', '-r', '__ns:=/matched')
    try:
        probe.listen('m_diag', DiagnosticArray, '/diagnostics', 50)

        def reported() -> list[str]:
            return [kv.value for a in probe.received['m_diag'] for s in a.status
                    if s.hardware_id == 'segment_node'
                    for kv in s.values if kv.key == 'input_publishers']

        diag_sub = list(probe.node.subscriptions)[-1]
        # the node is up and its diagnostics reach us (both sides of that pair matched)
        assert probe.spin_until(lambda: diag_sub.get_publisher_count() > 0, 30.0)
        probe.spin_until(lambda: False, 1.0)
        assert reported() == []   # nothing yet: the period is a minute
        camera = probe.node.create_publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
        assert probe.spin_until(lambda: '1' in reported(), 20.0), reported()
        assert set(reported()) <= {'0', '1'}
        probe.node.destroy_publisher(camera)   # gone: reported at once as well
        assert probe.spin_until(lambda: reported()[-1] == '0', 20.0), reported()
    finally:
        code, out = stop_node(proc, signal.SIGINT)
    assert code == 0, out
