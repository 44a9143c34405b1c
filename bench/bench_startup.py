#!/usr/bin/env python3
"""Start-up and stop of a replay: seconds from the command to the first frame sent, and from
the command to its exit, for the sample bag and the kinematic backend (which answers at
once, so the rest of the run is the graph's own overhead).

Each run is `offemma-replay BAG --backend kinematic --out TMP` as a user types it (its own
process, starting its own offemma-graph); the first frame's wall time and the start's steps
come from report.json's `startup`. The table gives the median, min and max over --repeats
runs, each step's median time since the command, and the share of CPU time the hypervisor
gave other guests meanwhile (bench/cpu_steal.py). A run whose stderr holds a warning is
counted and its lines printed.

    .venv/bin/python bench/bench_startup.py [--bag bags/rellis_like_arc.bag] [--repeats 5]
                                            [--json OUT] [-- EXTRA REPLAY ARGS]

It runs in its own DDS domain (ROS_DOMAIN_ID, default random 101-200) with localhost
discovery, so it never talks to a running graph.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from command_runs import own_domain_environment, spread_row, tool
from cpu_steal import cpu_times, format_stolen, stolen_percent

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BAG = REPO / 'bags' / 'rellis_like_arc.bag'
#: report.json's startup steps, in the order they happen.
STEPS = ('graph_started', 'replay_node', 'graph_ready', 'graph_matched', 'first_frame')


def one_run(bag: Path, extra: list[str], env: dict[str, str]) -> dict[str, Any]:
    """One replay: seconds since the command of each start step and of its exit."""
    with tempfile.TemporaryDirectory(prefix='bench-startup-') as tmp:
        out = Path(tmp) / 'out'
        argv = [*tool('offemma-replay', 'offemma_planner.replay.cli'), str(bag),
                '--backend', 'kinematic', '--out', str(out),
                '--no-progress', *extra]
        started = time.time()
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
        ended = time.time()
        if proc.returncode != 0:
            raise RuntimeError(f'offemma-replay exited {proc.returncode}:\n{proc.stderr[-2000:]}')
        report = json.loads((out / 'report.json').read_text())
    steps = {name: report['startup'][name] - started for name in STEPS
             if name in report.get('startup', {})}
    warnings = [line for line in proc.stderr.splitlines() if 'warning' in line]
    return {'first_frame_s': steps.get('first_frame'), 'exit_s': ended - started,
            'steps_s': steps, 'warnings': warnings, 'frames': report.get('frames_total'),
            'failures': report.get('failures'), 'l2_avg': report.get('l2_avg')}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--bag', type=Path, default=DEFAULT_BAG)
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--json', type=Path, default=None, help='write the runs here too')
    parser.add_argument('extra', nargs='*', help='more offemma-replay arguments (after --)')
    args = parser.parse_args()
    env = own_domain_environment()
    env.setdefault('OFFEMMA_CONFIG_DIR', str(REPO / 'config'))
    before = cpu_times()
    runs = []
    for i in range(args.repeats):
        run = one_run(args.bag, args.extra, env)
        runs.append(run)
        print(f'run {i + 1}: first frame {run["first_frame_s"]:.2f} s, exit {run["exit_s"]:.2f} s'
              + (f', {len(run["warnings"])} warning(s)' if run['warnings'] else ''),
              file=sys.stderr)
        for line in run['warnings']:
            print(f'  {line}', file=sys.stderr)
    stolen = stolen_percent(before, cpu_times())


    print(f'{args.bag.name}, kinematic backend, {args.repeats} runs, CPU stolen '
          f'{format_stolen(stolen)} %, warnings {sum(len(r["warnings"]) for r in runs)}')
    print('| Seconds since the command | median | min | max |')
    print('|---|---|---|---|')
    print(spread_row('first frame sent', [r['first_frame_s'] for r in runs]))
    print(spread_row('exit', [r['exit_s'] for r in runs]))
    for step in STEPS[:-1]:
        values = [r['steps_s'][step] for r in runs if step in r['steps_s']]
        if values:
            print(spread_row(f'step: {step}', values))
    if args.json is not None:
        args.json.write_text(json.dumps({'runs': runs, 'cpu_stolen_percent': stolen}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
