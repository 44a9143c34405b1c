"""Time the VP-Block per stage at 1920x1200: the built-in stage 1 + stage 2, and a
SegFormer-b0-sized network (random weights, SegformerConfig defaults) at its usual 512x512
input, as the pipeline runs them. Prints a Markdown table of medians.

    .venv/bin/python bench/bench_segment.py [--runs 15] [--image FRAME.jpg] [--no-segformer]
                                            [--opencv-threads N] [--node SECONDS [--rate HZ]]

`--opencv-threads 1` times it as segment_node runs it by default (its `opencv_threads`);
the CPU column is the process's CPU time per frame, OpenCV's worker threads included.

Without --image it uses the RELLIS-3D example frame where present, else a synthetic scene.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

# Same isolation as the tests, although nothing here talks DDS.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(101, 200)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('HF_HUB_OFFLINE', '1')

import cv2
import numpy as np

from offemma_msgs_py.image import use_opencv_threads
from offemma_msgs_py.memory import keep_large_buffers
from offemma_segment.pipeline import PipelineConfig, VisualPromptPipeline

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO.parent / 'shared' / 'data' / 'rellis3d-example' / 'frame000104-1581624663_149.jpg'
STAGES = ('stage1', 'stage2', 'render', 'total')


def load_frame(path: str | None) -> tuple[np.ndarray, str]:
    candidate = Path(path) if path else EXAMPLE
    if candidate.is_file():
        bgr = cv2.imread(str(candidate), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SystemExit(f'{candidate}: cannot read as an image')
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        name = 'RELLIS-3D frame000104' if not path else candidate.name
    else:
        sys.path.insert(0, str(REPO / 'test' / 'segment'))
        from conftest import make_scene  # the tests' synthetic scene

        rgb, name = make_scene(1920, 1200).rgb, 'synthetic scene'
    if rgb.shape[:2] != (1200, 1920):
        rgb = cv2.resize(rgb, (1920, 1200), interpolation=cv2.INTER_AREA)
    return rgb, name


def time_pipeline(pipeline: VisualPromptPipeline, rgb: np.ndarray, runs: int
                  ) -> dict[str, float]:
    pipeline.segment(rgb)  # warm-up (first calls allocate, torch builds kernels)
    samples: dict[str, list[float]] = {stage: [] for stage in STAGES}
    samples['wall'], samples['cpu'] = [], []
    for _ in range(runs):
        start, cpu_start = time.perf_counter(), time.process_time()
        result = pipeline.segment(rgb)
        samples['wall'].append((time.perf_counter() - start) * 1000.0)
        samples['cpu'].append((time.process_time() - cpu_start) * 1000.0)
        for stage in STAGES:
            samples[stage].append(result.timings_ms[stage])
    return {key: statistics.median(values) for key, values in samples.items()}


def segformer_b0(directory: Path) -> Path:
    from transformers import (
        SegformerConfig,
        SegformerForSemanticSegmentation,
        SegformerImageProcessor,
    )

    config = SegformerConfig(num_labels=4)  # defaults are MiT-b0: hidden sizes 32,64,160,256
    SegformerForSemanticSegmentation(config).save_pretrained(directory)
    SegformerImageProcessor(size={'height': 512, 'width': 512}).save_pretrained(directory)
    return directory


def bench_node(rgb: np.ndarray, seconds: float, rate_hz: float) -> None:
    """segment_node in its own process over DDS: camera frames at rate_hz, outputs counted."""
    import signal
    import subprocess

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image

    from offemma_msgs_py import topics
    from offemma_msgs_py.image import numpy_to_image
    from offemma_msgs_py.qos import IMAGE_QOS
    from offemma_msgs_py.stamps import stamp_to_ns
    from offemma_msgs_py.types import rclpy_types

    script = Path(sys.executable).with_name('segment_node')
    proc = subprocess.Popen([str(script), '--ros-args', '-p', 'diagnostics_period_s:=0.5'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_segment_camera', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    sent: dict[int, float] = {}
    latencies: list[float] = []
    diagnostics: dict[str, str] = {}

    def on_labels(msg: Image) -> None:
        key = stamp_to_ns(msg.header.stamp)
        if key in sent:
            latencies.append((time.perf_counter() - sent[key]) * 1000.0)

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith('segment_node'):
                diagnostics.update({kv.key: kv.value for kv in status.values})

    node.create_subscription(Image, '/' + topics.SEGMENTATION_LABELS, on_labels, IMAGE_QOS)
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, 10)
    camera = node.create_publisher(Image, topics.CAMERA_IMAGE, IMAGE_QOS)
    types = rclpy_types()
    try:
        deadline = time.monotonic() + 30.0  # wait for the node to come up and match
        while camera.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        start = time.monotonic()
        count = 0
        while time.monotonic() - start < seconds:
            count += 1
            header = types.Header(frame_id='pylon_camera')
            header.stamp.sec, header.stamp.nanosec = 1000 + count, 0
            msg = numpy_to_image(types, rgb, 'rgb8', header)
            sent[stamp_to_ns(header.stamp)] = time.perf_counter()
            camera.publish(msg)
            next_frame = start + count / rate_hz
            while time.monotonic() < next_frame:
                executor.spin_once(timeout_sec=max(0.0, next_frame - time.monotonic()))
        settle = time.monotonic() + 2.0
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.1)
    finally:
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=15)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    print()
    print(f'segment_node over DDS (separate process), 1920x1200 rgb8 at {rate_hz:g} Hz for '
          f'{seconds:g} s: sent {count}, outputs received {len(latencies)}, '
          f'median camera-to-labels latency '
          f'{statistics.median(latencies) if latencies else float("nan"):.1f} ms; node says '
          f'processed {diagnostics.get("frames_processed")}, dropped '
          f'{diagnostics.get("frames_dropped")}, bad {diagnostics.get("frames_bad")}, last '
          f'latency {diagnostics.get("last_latency_ms")} ms; exit code {code}.')


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=15)
    parser.add_argument('--image', default=None)
    parser.add_argument('--no-segformer', action='store_true')
    parser.add_argument('--opencv-threads', type=int, default=None, metavar='N',
                        help="cv2.setNumThreads(N) first (segment_node's default: 1; "
                             "0: OpenCV's default, one per core)")
    parser.add_argument('--node', type=float, default=0.0, metavar='SECONDS',
                        help='also run segment_node over DDS for this long (0: skip)')
    parser.add_argument('--rate', type=float, default=10.0, help='camera rate for --node')
    args = parser.parse_args(argv)
    import torch

    keep_large_buffers()   # as segment_node does: freed frame-size buffers are reused

    if args.opencv_threads is not None:
        try:
            use_opencv_threads(args.opencv_threads)
        except ValueError as exc:   # a negative count
            parser.error(f'--opencv-threads: {exc}')

    rgb, source = load_frame(args.image)
    rows = []
    builtin = VisualPromptPipeline(PipelineConfig())
    rows.append((builtin.stage1_name, time_pipeline(builtin, rgb, args.runs)))
    if not args.no_segformer:
        with tempfile.TemporaryDirectory() as tmp:
            weights = segformer_b0(Path(tmp) / 'segformer-b0-random')
            network = VisualPromptPipeline(PipelineConfig(
                stage1_backend='segformer', stage1_weights=str(weights),
                stage1_class_map='groups'))
            rows.append(('SegFormer-b0 (random weights), 512x512 input',
                         time_pipeline(network, rgb, max(3, args.runs // 3))))
    print(f'Input: {source}, 1920x1200 RGB; {os.cpu_count()} CPU cores, torch threads '
          f'{torch.get_num_threads()}, OpenCV threads {cv2.getNumThreads()}, CUDA '
          f'{"available" if torch.cuda.is_available() else "none"}'
          f'; median of {args.runs} runs (SegFormer: {max(3, args.runs // 3)}).')
    print()
    print('| stage 1 | stage 1 ms | stage 2 ms | render ms | total ms | CPU ms | frames/s |')
    print('|---|---|---|---|---|---|---|')
    for name, medians in rows:
        print(f'| {name} | {medians["stage1"]:.1f} | {medians["stage2"]:.1f} | '
              f'{medians["render"]:.1f} | {medians["wall"]:.1f} | {medians["cpu"]:.1f} | '
              f'{1000.0 / medians["wall"]:.1f} |')
    if args.node > 0:
        bench_node(rgb, args.node, args.rate)
    return 0


if __name__ == '__main__':
    sys.exit(main())
