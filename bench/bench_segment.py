"""Time the VP-Block per stage at 1920x1200: the built-in stage 1 + stage 2, and a
SegFormer-b0-sized network (random weights, SegformerConfig defaults) at its usual 512x512
input, as the pipeline runs them. Prints a Markdown table of medians.

    .venv/bin/python bench/bench_segment.py [--runs 15] [--image FRAME.jpg] [--no-segformer]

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
    samples['wall'] = []
    for _ in range(runs):
        start = time.perf_counter()
        result = pipeline.segment(rgb)
        samples['wall'].append((time.perf_counter() - start) * 1000.0)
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=15)
    parser.add_argument('--image', default=None)
    parser.add_argument('--no-segformer', action='store_true')
    args = parser.parse_args(argv)
    import torch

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
          f'{torch.get_num_threads()}, CUDA {"available" if torch.cuda.is_available() else "none"}'
          f'; median of {args.runs} runs (SegFormer: {max(3, args.runs // 3)}).')
    print()
    print('| stage 1 | stage 1 ms | stage 2 ms | render ms | total ms | frames/s |')
    print('|---|---|---|---|---|---|')
    for name, medians in rows:
        print(f'| {name} | {medians["stage1"]:.1f} | {medians["stage2"]:.1f} | '
              f'{medians["render"]:.1f} | {medians["wall"]:.1f} | '
              f'{1000.0 / medians["wall"]:.1f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
