#!/usr/bin/env python3
"""What the image an HTTP backend sends costs per frame: scaling the 1920x1200 visual prompt
to the model's pixel budget, then encoding it (the project's PNG writer, OpenCV's PNG
encoder as the planner used it before, JPEG), then base64.

CPU milliseconds (process time, OpenCV on one thread, as under a busy graph), medians of
--repeats. The frame is the RELLIS-3D example's overlay where ../shared is present, else a
synthetic scene.

    .venv/bin/python bench/bench_model_image.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import base64
import os
import platform
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np
from bench_segment import load_frame

from offemma_planner.backends.images import DEFAULT_MAX_PIXELS, fitted
from offemma_planner.backends.png import encode_png
from offemma_segment.pipeline import VisualPromptPipeline


def cpu_ms(step: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.process_time()
        step()
        times.append((time.process_time() - start) * 1e3)
    return statistics.median(times)


def opencv_png(rgb: np.ndarray) -> bytes:
    """The planner's encoder before backends/png.py: level 1, zlib's run-length strategy."""
    ok, data = cv2.imencode('.png', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_PNG_COMPRESSION, 1,
                             cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE])
    assert ok
    return data.tobytes()


def jpeg(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode('.jpg', cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return data.tobytes()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=15)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    camera, source = load_frame(None)
    overlay = VisualPromptPipeline().segment(camera).overlay
    model_image = fitted(overlay, DEFAULT_MAX_PIXELS)
    height, width = model_image.shape[:2]
    print(f'{source} overlay 1920x1200 -> {width}x{height} ({DEFAULT_MAX_PIXELS} pixel '
          f'budget); {platform.machine()}, {os.cpu_count()} CPUs, load average '
          f'{os.getloadavg()[0]:.1f}; median of {args.repeats}\n')
    print('| step | CPU ms | bytes |')
    print('| --- | ---: | ---: |')
    print(f'| scale to the budget (OpenCV area resize) | '
          f'{cpu_ms(lambda: fitted(overlay, DEFAULT_MAX_PIXELS), args.repeats):.1f} | |')
    for name, encode in (('PNG, backends/png.py (Up filter, ISA-L deflate)', encode_png),
                         ('PNG, OpenCV level 1 run-length (before)', opencv_png),
                         ('JPEG quality 95 (openai.image_format: jpeg)', jpeg)):
        data = encode(model_image)
        print(f'| {name} | {cpu_ms(lambda e=encode: e(model_image), args.repeats):.1f} | '
              f'{len(data)} |')
    data = encode_png(model_image)
    print(f'| base64 of the PNG | {cpu_ms(lambda: base64.b64encode(data), args.repeats):.1f} '
          f'| {len(base64.b64encode(data))} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
