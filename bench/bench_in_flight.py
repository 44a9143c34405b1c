#!/usr/bin/env python3
"""Replay throughput against a slow model server, for K = 1, 2, 4, 8, 16 frames in flight.

A loopback stand-in (bench/standin_server.py) answers every chat-completions request after
--delay seconds however many are in flight, as a serving engine with batch room to spare
does. `offemma-replay --in-flight K` runs the sample bag through the full graph (segment_node
+ planner_node with max_in_flight K, backend openai, COT-SC with N = --samples; --vp off:
planner_node alone on the raw image) in lockstep;
the table gives report.json's throughput_fps (frames over the replay loop's wall time, graph
start-up excluded), its median over --repeats runs, the speed-up over K = 1 and the CPU time the
hypervisor gave other guests meanwhile (bench/cpu_steal.py). With
--servers M the planner gets M stand-ins as a list of base URLs (the server pool).

    .venv/bin/python bench/bench_in_flight.py [--ks 1,2,4,8,16] [--delay 1.0] [--samples 5]
                                              [--servers 1] [--vp on|off] [--repeats 1]
                                              [--frames N] [--json OUT]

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
from pathlib import Path
from typing import Any

from cpu_steal import cpu_times, format_stolen, stolen_percent
from standin_server import StandinServer

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BAG = REPO / 'bags' / 'rellis_like_arc.bag'


def replay(out: Path, k: int, urls: list[str], args: argparse.Namespace,
           env: dict[str, str]) -> dict[str, Any]:
    """One offemma-replay run; its report.json."""
    cmd = [sys.executable, '-m', 'offemma_planner.replay.cli', str(args.bag), '--out', str(out),
           '--backend', 'openai', '--model', 'standin', '--method', 'cot-sc',
           '--samples', str(args.samples), '--vp', args.vp, '--in-flight', str(k),
           '--timeout', str(max(30.0, 10 * args.delay)), '--no-progress',
           '--set', f'planner_node:openai.base_url={",".join(urls)}']
    if args.max_frames:
        cmd += ['--max-frames', str(args.max_frames)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800,
                          check=False)
    if proc.returncode != 0:
        raise RuntimeError(f'K = {k}: offemma-replay exited {proc.returncode}:\n'
                           f'{proc.stderr[-2000:]}')
    report: dict[str, Any] = json.loads((out / 'report.json').read_text())
    return report


def sample_like_bag(path: Path, frames: int) -> Path:
    """A bag like bags/rellis_like_arc.bag (see bags/README.md) with `frames` frames."""
    from offemma_planner.evaluation.make_bag import BagSpec, make_bag

    spec = BagSpec(fmt='ros1', frames=frames, rate_hz=10.0, drive='arc', curvature=0.05,
                   seed=3, lead_in_s=2.0, tail_s=3.5, compression='lz4')
    return make_bag(path, spec).path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='\n\n'.join(__doc__.split('\n\n')[1:]))
    parser.add_argument('--bag', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--ks', default='1,2,4,8,16', help='frames in flight to try')
    parser.add_argument('--delay', type=float, default=1.0, help='stand-in seconds per request')
    parser.add_argument('--samples', type=int, default=5, help="COT-SC's N (5)")
    parser.add_argument('--servers', type=int, default=1, help='stand-ins in the pool (1)')
    parser.add_argument('--vp', choices=('on', 'off'), default='on',
                        help='on: segment_node in the loop (the full graph); off: raw image')
    parser.add_argument('--repeats', type=int, default=1, help='runs per K (1)')
    parser.add_argument('--max-frames', type=int, default=None)
    parser.add_argument('--frames', type=int, default=None,
                        help='replay a bag of this many frames made like the sample bag (its '
                             'bags/README.md command) instead of --bag: in 40 frames at K = 16 '
                             "the first frames' fill and the last ones' drain weigh much")
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args(argv)
    try:
        ks = [int(k) for k in args.ks.split(',')]
    except ValueError:
        parser.error(f'--ks must be comma-separated integers, got {args.ks!r}')
    if any(k < 1 for k in ks) or args.delay < 0 or args.servers < 1 or args.repeats < 1:
        parser.error('--ks, --servers and --repeats must be >= 1, --delay >= 0')

    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(101, 200)))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.setdefault('HF_HUB_OFFLINE', '1')
    env.setdefault('OFFEMMA_CONFIG_DIR', str(REPO / 'config'))
    if args.frames is not None and args.frames < 1:
        parser.error('--frames must be >= 1')
    servers = [StandinServer(args.delay).__enter__() for _ in range(args.servers)]
    rows: dict[int, dict[str, Any]] = {}
    try:
        with tempfile.TemporaryDirectory(prefix='bench-in-flight-') as tmp:
            if args.frames is not None:
                args.bag = sample_like_bag(Path(tmp) / f'arc-{args.frames}.bag', args.frames)
            for k in ks:
                runs = []
                cpu_before = cpu_times()
                for repeat in range(args.repeats):
                    before = sum(server.requests for server in servers)
                    report = replay(Path(tmp) / f'k{k}-{repeat}', k,
                                    [server.base_url for server in servers], args, env)
                    report['requests'] = sum(server.requests for server in servers) - before
                    runs.append(report)
                    print(f'K = {k} run {repeat + 1}: {report["throughput_fps"]:.2f} frames/s, '
                          f'{report["frames_total"]} frames, {report["failures"]} failures',
                          file=sys.stderr)
                fps = [run['throughput_fps'] for run in runs]
                rows[k] = {'fps': fps, 'median_fps': statistics.median(fps),
                           'frames': runs[0]['frames_total'],
                           'failures': [run['failures'] for run in runs],
                           'requests': [run['requests'] for run in runs],
                           'max_active': max(server.max_active for server in servers),
                           'cpu_stolen_percent': stolen_percent(cpu_before, cpu_times())}
    finally:
        for server in servers:
            server.close()

    base = rows[ks[0]]['median_fps']
    print(f'\nReplay against {args.servers} stand-in server(s) answering after {args.delay:g} s, '
          f'{args.bag.name}, lockstep, COT-SC N = {args.samples}, '
          f'{"full graph" if args.vp == "on" else "planner only (--vp off)"}, median of '
          f'{args.repeats} run(s) ({platform.machine()}, {os.cpu_count()} CPUs, load average '
          f'{os.getloadavg()[1]:.1f} over 5 min)\n')
    print(f'| K in flight | frames | frames/s | x K = {ks[0]} | failures | requests '
          '| CPU stolen (%) |')
    print('| ---: | ---: | ---: | ---: | ---: | ---: | ---: |')
    for k, row in rows.items():
        print(f'| {k} | {row["frames"]} | {row["median_fps"]:.2f} | '
              f'{row["median_fps"] / base:.1f} | {sum(row["failures"])} | '
              f'{statistics.median(row["requests"]):.0f} | '
              f'{format_stolen(row["cpu_stolen_percent"])} |')
    if args.json:
        args.json.write_text(json.dumps({'delay_s': args.delay, 'samples': args.samples,
                                         'servers': args.servers, 'rows': rows}, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
