#!/usr/bin/env python3
"""A scenario suite against a plain replay of its source bag, frames per second, kinematic
backend (the model answers at once: what is left is start-up and the graph's own work).

The suite (--cases-per-type of each type, 8 frames a case) is built once from --bag; then,
--repeats times, `offemma-replay BAG` and `offemma-replay --suite MANIFEST` run as a user
types them (their own processes, the suite on one graph for all its cases). Frames per
second are frames replayed over the command's wall time, start-up and stop included; the
plain replay's in-loop rate (report.json throughput_fps) is printed beside it. Medians,
min and max over the repeats, and the CPU share the hypervisor gave other guests.

    .venv/bin/python bench/bench_suite.py [--bag bags/rellis_like_arc.bag]
                                          [--cases-per-type 3] [--repeats 3]

Its own DDS domain (ROS_DOMAIN_ID, default random 101-200), localhost discovery.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from command_runs import own_domain_environment, spread_row, tool
from cpu_steal import cpu_times, format_stolen, stolen_percent

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BAG = REPO / 'bags' / 'rellis_like_arc.bag'


def timed(argv: list[str], env: dict[str, str]) -> float:
    started = time.monotonic()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'{" ".join(argv)} exited {proc.returncode}:\n{proc.stderr[-2000:]}')
    return time.monotonic() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--bag', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--cases-per-type', type=int, default=3)
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    env = own_domain_environment()
    replay = tool('offemma-replay', 'offemma_planner.replay.cli')
    common = ['--backend', 'kinematic', '--no-progress']
    with tempfile.TemporaryDirectory(prefix='bench-suite-') as tmp:
        root = Path(tmp)
        subprocess.run([*tool('offemma-scenario', 'offemma_planner.scenario.cli'), 'build',
                        str(root / 'suite'), '--from', str(args.bag), '--cases-per-type',
                        str(args.cases_per_type)], env=env, check=True, capture_output=True)
        manifest = root / 'suite' / 'manifest.yaml'
        before = cpu_times()
        plain_fps, loop_fps, suite_fps, suite_s = [], [], [], []
        for i in range(args.repeats):
            out = root / f'plain{i}'
            wall = timed([*replay, str(args.bag), '--out', str(out), *common], env)
            report = json.loads((out / 'report.json').read_text())
            plain_fps.append(report['frames_total'] / wall)
            loop_fps.append(report['throughput_fps'])
            out = root / f'suite{i}'
            wall = timed([*replay, '--suite', str(manifest), '--out', str(out), *common], env)
            report = json.loads((out / 'report.json').read_text())
            suite_fps.append(report['frames_total'] / wall)
            suite_s.append(wall)
            print(f'run {i + 1}: plain {plain_fps[-1]:.2f} frames/s, suite '
                  f'{suite_fps[-1]:.2f} frames/s ({report["cases_run"]} cases, '
                  f'{report["frames_total"]} frames in {wall:.1f} s)', file=sys.stderr)
        stolen = stolen_percent(before, cpu_times())


    print(f'{args.bag.name}, kinematic backend, {args.cases_per_type} cases a type, '
          f'{args.repeats} runs, CPU stolen {format_stolen(stolen)} %')
    print('| what | median | min | max |')
    print('|---|---|---|---|')
    print(spread_row('plain replay, frames/s (command wall time)', plain_fps))
    print(spread_row('plain replay, frames/s in the loop (throughput_fps)', loop_fps))
    print(spread_row('suite, frames/s (command wall time)', suite_fps))
    print(spread_row('suite, seconds', suite_s))
    ratios = [s / p for s, p in zip(suite_fps, plain_fps, strict=True)]
    print(spread_row('suite / plain (wall time)', ratios))
    return 0


if __name__ == '__main__':
    sys.exit(main())
