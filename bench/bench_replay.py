#!/usr/bin/env python3
"""Replay throughput: frames/s through the full graph with the model-free kinematic backend.

The kinematic backend answers at once, so the figure is the graph's own overhead per frame
(DDS transport of 1920x1200 frames, segmentation, planning bookkeeping, the replay's
publishing, scoring and recording), the ceiling a real model's latency adds to. Each variant
runs `offemma-replay` (which starts `offemma-graph`) --repeats times in lockstep (the -k4
variants with --in-flight 4, so that the replay, the segment node and the planner each work
on a frame of their own at once); the table
gives the median, min and max of report.json's throughput_fps (frames over the replay loop's
wall time, graph start-up excluded), and the share of CPU time the hypervisor gave other
guests meanwhile (bench/cpu_steal.py), which on a shared machine moves these figures.

    .venv/bin/python bench/bench_replay.py [--bag bags/rellis_like_arc.bag] [--repeats 3]
                                           [--max-frames N] [--variants NAME,...] [--json OUT]

It runs in its own DDS domain (ROS_DOMAIN_ID, default random 101-200) with localhost
discovery, so it never talks to a running graph.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import statistics
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpu_steal import cpu_times, format_stolen, stolen_percent

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BAG = REPO / 'bags' / 'rellis_like_arc.bag'


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    args: tuple[str, ...]


VARIANTS = [
    Variant('full-graph', 'segment_node + planner_node, VP overlay, replay.mcap with JPEG images',
            ('--vp', 'on')),
    Variant('full-graph-no-images-recorded', 'as full-graph, images left out of replay.mcap',
            ('--vp', 'on', '--record-images', 'none')),
    Variant('planner-only', 'planner_node alone, VP off (raw camera image), JPEG recording',
            ('--vp', 'off')),
    Variant('full-graph-k4', 'as full-graph, 4 frames in flight (each process works on its '
            'own frame)', ('--vp', 'on', '--in-flight', '4')),
    Variant('full-graph-k4-no-images-recorded', 'as full-graph-k4, images left out of '
            'replay.mcap', ('--vp', 'on', '--in-flight', '4', '--record-images', 'none')),
]


def run_once(bag: Path, variant: Variant, out: Path, env: dict[str, str],
             max_frames: int | None) -> dict[str, Any]:
    cmd = [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--out', str(out),
           '--backend', 'kinematic', '--no-progress', *variant.args]
    if max_frames:
        cmd += ['--max-frames', str(max_frames)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900,
                          check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'{variant.name}: offemma-replay exited {proc.returncode}:\n'
                           f'{proc.stderr[-2000:]}')
    return json.loads((out / 'report.json').read_text())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--bag', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--max-frames', type=int, default=None)
    parser.add_argument('--variants', default=','.join(v.name for v in VARIANTS))
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args()
    chosen = [v for v in VARIANTS if v.name in args.variants.split(',')]
    if not chosen:
        parser.error(f'no such variant; choose from {", ".join(v.name for v in VARIANTS)}')
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(101, 200)))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.setdefault('HF_HUB_OFFLINE', '1')
    env.setdefault('OFFEMMA_CONFIG_DIR', str(REPO / 'config'))
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix='bench-replay-') as tmp:
        for variant in chosen:
            runs = []
            before = cpu_times()
            for k in range(args.repeats):
                report = run_once(args.bag, variant, Path(tmp) / f'{variant.name}-{k}', env,
                                  args.max_frames)
                runs.append(report)
                print(f'{variant.name} run {k + 1}: {report["throughput_fps"]:.2f} frames/s, '
                      f'{report["frames_total"]} frames, {report["failures"]} failures',
                      file=sys.stderr)
            fps = [r['throughput_fps'] for r in runs]
            stolen = stolen_percent(before, cpu_times())
            results[variant.name] = {
                'cpu_stolen_percent': stolen,
                'description': variant.description, 'fps': fps,
                'median_fps': statistics.median(fps), 'min_fps': min(fps), 'max_fps': max(fps),
                'frames': runs[0]['frames_total'], 'failures': [r['failures'] for r in runs],
                'l2_avg': [r['l2_avg'] for r in runs],
                'backend': runs[0]['backend'],
            }
    print(f'Replay throughput, {args.bag.name}, lockstep, backend kinematic, '
          f'median of {args.repeats} runs ({platform.machine()}, {os.cpu_count()} CPUs)\n')
    print('| Variant | What runs | Frames | frames/s (median) | min | max | s/frame | Failures '
          '| L2 avg (m) | CPU stolen (%) |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for name, r in results.items():
        l2 = [v for v in r['l2_avg'] if v is not None]
        print(f'| {name} | {r["description"]} | {r["frames"]} | {r["median_fps"]:.2f} | '
              f'{r["min_fps"]:.2f} | {r["max_fps"]:.2f} | {1 / r["median_fps"]:.2f} | '
              f'{sum(r["failures"])} | {max(l2) if l2 else float("nan"):.3f} | '
              f'{format_stolen(r["cpu_stolen_percent"])} |')
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
