#!/usr/bin/env python3
"""Where a replay's time goes: CPU per process, and the replay loop's steps per frame.

Runs one `offemma-replay` in this process under cProfile (the loop runs on the main thread)
while a sampler reads the CPU time of this process and of every process the replay started
(offemma-graph, segment_node, planner_node). Prints two tables: CPU milliseconds per frame
by process (over the whole run, and in the loop alone: from the first frame written to
frames.jsonl to the last), and the main thread's wall milliseconds per frame in each step
of the lockstep loop (read the frame from the bag, which the prefetcher does on its own
thread, publish odometry, publish the frame, wait for the answer, score and write it). What
the replay's other threads do (reading ahead, the executor receiving the graph's outputs,
recording replay.mcap) is its CPU minus the main thread's. Its first line gives
report.json's frames/s and the rate from the first frame written to the last, which leaves
out the start (the odometry handshake, the first frame every process sees).

    .venv/bin/python bench/profile_replay.py [BAG] [-- REPLAY OPTIONS...]

e.g. `bench/profile_replay.py bags/rellis_like_arc.bag -- --backend kinematic --in-flight 4`.
Figures from one run; the machine's load average is printed beside them.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import random
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import psutil

from offemma_planner.replay import cli

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BAG = REPO / 'bags' / 'rellis_like_arc.bag'

# (step, the functions whose cumulative time it is); the first match in a file wins.
STEPS = (
    ('read the frame from the bag (decompress, deserialise)', 'bags.py', 'iter_frames'),
    ('publish odometry and /clock', 'feeder.py', 'odometry_until'),
    ('convert and publish the frame', 'feeder.py', 'send_frame'),
    ('wait for the segment node to pass the frame on (frames in flight)', 'replay_node.py',
     'wait_passed_on'),
    ('wait for the answer', 'replay_node.py', 'take'),
    ('score, write frames.jsonl, draw overlays', 'frame_scorer.py', '__call__'),
    ('the whole loop', 'pacing.py', 'run_frames'),
)


def process_name(process: psutil.Process, me: int) -> str:
    if process.pid == me:
        return 'offemma-replay (all threads)'
    command = ' '.join(process.cmdline())
    for name in ('segment_node', 'planner_node'):
        if name in command:
            return name
    return 'offemma-graph' if 'graph' in command else command[:40]


class CpuSampler(threading.Thread):
    """The CPU time (user + system) of this process and its descendants, sampled.

    It also watches frames.jsonl: the CPU totals when its first line appeared and when its
    last one did bound the loop window, which leaves out the start (imports, the graph
    coming up) and the report (plots), so that a short bag's figures are per frame."""

    def __init__(self, frames_file: Path) -> None:
        super().__init__(daemon=True)
        self.me = os.getpid()
        self.frames_file = frames_file
        self.cpu: dict[int, tuple[str, float]] = {}
        self.stop = threading.Event()
        # (frames written, totals, when): the first and the newest sample that saw more
        self.window: list[tuple[int, Counter[str], float]] = []

    def run(self) -> None:
        root = psutil.Process(self.me)
        while not self.stop.wait(0.2):
            for process in [root, *root.children(recursive=True)]:
                try:
                    times = process.cpu_times()
                    # named at every sample: a child first seen between fork and exec still
                    # shows its parent's command line (segment_node counted as offemma-graph)
                    self.cpu[process.pid] = (process_name(process, self.me),
                                             times.user + times.system)
                except psutil.Error:
                    continue
            written = self._frames_written()
            if written and (not self.window or written > self.window[-1][0]):
                self.window[1:] = [(written, self.by_name(), time.monotonic())]
                if len(self.window) == 1:
                    self.window.insert(0, self.window[0])

    def _frames_written(self) -> int:
        try:
            with self.frames_file.open('rb') as lines:
                return sum(1 for _ in lines)
        except OSError:
            return 0

    def by_name(self) -> Counter[str]:
        totals: Counter[str] = Counter()
        for name, seconds in self.cpu.values():
            totals[name] += seconds
        return totals

    def loop_ms_per_frame(self) -> dict[str, float]:
        """CPU ms per frame between the first and the last frame written (empty when the
        loop was too short to see twice)."""
        if len(self.window) < 2 or self.window[1][0] <= self.window[0][0]:
            return {}
        (first, before, _), (last, after, _) = self.window
        return {name: 1e3 * (after[name] - before.get(name, 0.0)) / (last - first)
                for name in after}

    def loop_fps(self) -> float | None:
        """Frames per second between the first and the last frame written (the pipeline's
        steady rate: the start and the first frame's set-up left out), to the sampling's
        0.2 s."""
        if len(self.window) < 2 or self.window[1][2] <= self.window[0][2]:
            return None
        (first, _, started), (last, _, ended) = self.window
        return (last - first) / (ended - started)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ours, replay_options = (argv[:argv.index('--')], argv[argv.index('--') + 1:]) \
        if '--' in argv else (argv, [])
    parser = argparse.ArgumentParser(
        description=__doc__.split('\n\n')[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='\n\n'.join(__doc__.split('\n\n')[1:]))
    parser.add_argument('bag', nargs='?', type=Path, default=DEFAULT_BAG)
    args = parser.parse_args(ours)
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(101, 200)))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ.setdefault('OFFEMMA_CONFIG_DIR', str(REPO / 'config'))
    if '--backend' not in replay_options:
        replay_options += ['--backend', 'kinematic']

    with tempfile.TemporaryDirectory(prefix='profile-replay-') as tmp:
        out = Path(tmp) / 'out'
        sampler = CpuSampler(out / 'frames.jsonl')
        sampler.start()
        profile = cProfile.Profile()
        started = time.monotonic()
        status = profile.runcall(cli.main, [str(args.bag), '--out', str(out), '--no-progress',
                                            *replay_options])
        wall = time.monotonic() - started
        sampler.stop.set()
        sampler.join()
        report = (out / 'report.json').read_text() if (out / 'report.json').exists() else ''
    if status != 0 or not report:
        print(f'profile_replay: offemma-replay exited {status}', file=sys.stderr)
        return 1
    stats = pstats.Stats(profile)
    summary = json.loads(report)
    frames = max(1, int(summary['frames_total']))
    cumulative: dict[str, float] = {}
    for (path, _line, function), row in stats.stats.items():  # type: ignore[attr-defined]
        for step, file, name in STEPS:
            if path.endswith(file) and function == name and step not in cumulative:
                cumulative[step] = row[3]
    load = os.getloadavg()
    steady = sampler.loop_fps()
    print(f'\n{args.bag.name}, {frames} frames, options {" ".join(replay_options)}; '
          f'{summary["throughput_fps"]:.2f} frames/s in the loop (report.json), '
          f'{"n/a" if steady is None else f"{steady:.2f}"} from the first frame written to '
          f'the last; {wall:.1f} s wall in all; {os.cpu_count()} CPUs, load average '
          f'{load[0]:.1f}\n')
    in_loop = sampler.loop_ms_per_frame()
    print('| process | CPU s | CPU ms per frame (whole run) | CPU ms per frame in the loop |')
    print('| --- | ---: | ---: | ---: |')
    for name, seconds in sampler.by_name().most_common():
        loop = f'{in_loop[name]:.0f}' if name in in_loop else 'n/a'
        print(f'| {name} | {seconds:.1f} | {1e3 * seconds / frames:.0f} | {loop} |')
    print('\n| replay loop step (main thread) | wall ms per frame |')
    print('| --- | ---: |')
    for step, _file, _name in STEPS:
        if step in cumulative:
            print(f'| {step} | {1e3 * cumulative[step] / frames:.0f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
