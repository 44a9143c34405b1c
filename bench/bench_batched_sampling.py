#!/usr/bin/env python3
"""COT-SC's N chains of one frame: one batched generate call against N sequential calls.

Both go through TransformersBackend.generate (chat template, image processing, generate,
decoding), on the same image and prompt, with every sequence forced to exactly
--max-new-tokens tokens (min_new_tokens = max_new_tokens), so the two do the same work in
tokens. Prints a Markdown table of medians over --repeats runs (after one warm-up of each).

    .venv/bin/python bench/bench_batched_sampling.py [--chains 5] [--max-new-tokens 64]
                                                     [--repeats 7] [--model DIR] [--json OUT]
                                                     [--threads T]

Without --model it builds the tiny random-weight Qwen2.5-VL of the test suite in a temporary
directory (a few seconds); with --model it loads that checkpoint directory or cached hub id.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
# Same isolation as the test suite, should anything here ever touch ROS.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(101, 200)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('HF_HUB_OFFLINE', '1')


def request(samples: int, seed: int, max_new_tokens: int) -> Any:
    import numpy as np

    from offemma_planner.backends.base import GenerationRequest
    from offemma_planner.core.history import EgoHistory

    image = np.random.default_rng(0).integers(0, 256, size=(240, 320, 3), dtype=np.uint8)
    history = EgoHistory(times=(-2.0, -1.0, 0.0), speeds=(2.0, 2.2, 2.4),
                         curvatures=(0.0, 0.01, 0.0), complete=True)
    return GenerationRequest(
        system_prompt='You are the planner of an off-road vehicle.',
        user_prompt='Describe the scene, the objects, your intent, then give [(v, c), ...].',
        images=(image,), samples=samples, history=history, stamp=0.0, prompt_hash='bench',
        max_new_tokens=max_new_tokens, temperature=0.7, top_p=0.9, seed=seed)


def timed(function: Any) -> tuple[float, float]:
    """(wall ms, process CPU ms): CPU time is the steadier one on a shared machine."""
    wall, cpu = time.perf_counter(), time.process_time()
    function()
    return (time.perf_counter() - wall) * 1e3, (time.process_time() - cpu) * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--chains', type=int, default=5)
    parser.add_argument('--max-new-tokens', type=int, default=64)
    parser.add_argument('--repeats', type=int, default=7)
    parser.add_argument('--model', default='', help='checkpoint dir or hub id (default: tiny)')
    parser.add_argument('--json', default='', help='also write the figures to this file')
    parser.add_argument('--threads', type=int, default=0, help='torch CPU threads (0: default)')
    args = parser.parse_args(argv)

    import torch

    if args.threads > 0:
        torch.set_num_threads(args.threads)

    from offemma_planner.backends.transformers_backend import TransformersBackend

    with tempfile.TemporaryDirectory() as scratch:
        if args.model:
            model = args.model
        else:
            sys.path.insert(0, str(REPO / 'test' / 'planner'))
            from tiny_models import build_tiny_qwen2_5_vl

            start = time.perf_counter()
            model = str(build_tiny_qwen2_5_vl(Path(scratch) / 'tiny-qwen2_5_vl'))
            print(f'built the tiny Qwen2.5-VL in {time.perf_counter() - start:.1f} s')
        backend = TransformersBackend(model)
        # Every sequence gets exactly max_new_tokens tokens, so both modes decode as much.
        backend.hf_model.generation_config.min_new_tokens = args.max_new_tokens
        n, tokens = args.chains, args.max_new_tokens

        def batched() -> None:
            texts = backend.generate(request(n, 0, tokens))
            assert len(texts) == n

        def sequential() -> None:
            for i in range(n):
                assert len(backend.generate(request(1, i, tokens))) == 1

        batched()
        sequential()  # warm-up of both
        runs: dict[str, list[float]] = {'batched': [], 'sequential': []}
        cpu_runs: dict[str, list[float]] = {'batched': [], 'sequential': []}
        for _ in range(args.repeats):  # interleaved, so drift hits both alike
            for mode, function in (('batched', batched), ('sequential', sequential)):
                wall_ms, cpu_ms = timed(function)
                runs[mode].append(wall_ms)
                cpu_runs[mode].append(cpu_ms)
        backend.close()

    medians = {mode: statistics.median(times) for mode, times in runs.items()}
    cpu_medians = {mode: statistics.median(times) for mode, times in cpu_runs.items()}
    ratio = medians['sequential'] / medians['batched']
    cpu_ratio = cpu_medians['sequential'] / cpu_medians['batched']
    device = 'cuda' if torch.cuda.is_available() else 'cpu'
    print(f'\nN = {n} chains x {tokens} new tokens, {args.repeats} runs, model '
          f'{"tiny random Qwen2.5-VL" if not args.model else args.model}, {device}, '
          f'torch threads {torch.get_num_threads()}, {os.cpu_count()} CPUs\n')
    print('| mode | median wall ms | min wall ms | wall ms per chain | median CPU ms |')
    print('| --- | ---: | ---: | ---: | ---: |')
    for mode, times in runs.items():
        calls = '1 generate call' if mode == 'batched' else f'{n} generate calls'
        print(f'| {mode} ({calls}) | {medians[mode]:.1f} | {min(times):.1f} | '
              f'{medians[mode] / n:.1f} | {cpu_medians[mode]:.1f} |')
    load = os.getloadavg()
    print(f'\nsequential / batched = {ratio:.2f}x wall, {cpu_ratio:.2f}x CPU '
          f'(load average {load[0]:.1f} over 1 min)')
    if args.json:
        Path(args.json).write_text(json.dumps({
            'chains': n, 'max_new_tokens': tokens, 'repeats': args.repeats,
            'model': args.model or 'tiny-qwen2_5_vl', 'device': device,
            'machine': platform.platform(), 'cpus': os.cpu_count(), 'runs_ms': runs,
            'median_ms': medians, 'ratio': ratio, 'cpu_runs_ms': cpu_runs,
            'median_cpu_ms': cpu_medians, 'cpu_ratio': cpu_ratio, 'loadavg': load}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
