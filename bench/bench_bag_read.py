#!/usr/bin/env python3
"""What a replay pays to read its bag: CPU ms per frame, by chunk compression.

A replay reads its bags twice: index_bags (one pass: odometry, camera_info and the camera
frames' stamps) before it starts, then iter_frames (the prefetcher's producer) for the
frames it publishes. This script writes the sample bag's drive (bags/README.md: 40 frames
1920x1200 rgb8, arc, seed 3) as ROS1 with bz2, lz4 and uncompressed chunks to a temporary
folder with make_bag's own writer, then times both passes on each and prints a Markdown
table (medians over --repeats; CPU time of this process, all threads, per camera frame).

    .venv/bin/python bench/bench_bag_read.py [--frames 40] [--repeats 5]
                                             [--compressions bz2,lz4,none] [--bag PATH...]

--bag also times existing bags (any format index_bags reads), e.g. bags/rellis_like_arc.bag.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from offemma_planner.evaluation.bags import index_bags, iter_frames
from offemma_planner.evaluation.make_bag import BagSpec, make_bag


def sample_spec(compression: str, frames: int) -> BagSpec:
    """The generator arguments of bags/rellis_like_arc.bag, with the given chunk compression."""
    return BagSpec(fmt='ros1', frames=frames, rate_hz=10.0, drive='arc', curvature=0.05,
                   seed=3, lead_in_s=2.0, tail_s=3.5, compression=compression)


def cpu_ms(run: Callable[[], object]) -> tuple[float, float]:
    """CPU and wall milliseconds of one call."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    run()
    return (time.process_time() - cpu0) * 1e3, (time.perf_counter() - wall0) * 1e3


def measure(path: Path, repeats: int) -> dict[str, float]:
    index = index_bags([path])
    n = len(index.frames)
    wanted = {f.index for f in index.frames}

    def read_all() -> None:
        count = sum(1 for _ in iter_frames(index, wanted))
        if count != n:
            raise RuntimeError(f'{path}: read {count} frames, indexed {n}')

    index_runs = [cpu_ms(lambda: index_bags([path])) for _ in range(repeats)]
    frame_runs = [cpu_ms(read_all) for _ in range(repeats)]
    return {
        'frames': n, 'size_mb': path.stat().st_size / 1e6,
        'index_cpu': statistics.median(c for c, _ in index_runs) / n,
        'index_wall': statistics.median(w for _, w in index_runs) / n,
        'frames_cpu': statistics.median(c for c, _ in frame_runs) / n,
        'frames_wall': statistics.median(w for _, w in frame_runs) / n,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--frames', type=int, default=40, help='frames per generated bag (40)')
    p.add_argument('--repeats', type=int, default=5, help='runs per figure (median; 5)')
    p.add_argument('--compressions', default='bz2,lz4,none',
                   help='ROS1 chunk compressions to generate (default bz2,lz4,none)')
    p.add_argument('--bag', type=Path, nargs='*', default=[],
                   help='existing bags to time as well')
    args = p.parse_args(argv)
    if args.frames < 1 or args.repeats < 1:
        print('bench_bag_read: error: --frames and --repeats must be at least 1',
              file=sys.stderr)
        return 2
    rows: list[tuple[str, dict[str, float]]] = []
    with tempfile.TemporaryDirectory(prefix='bench_bag_read.') as tmp:
        for compression in [c for c in args.compressions.split(',') if c]:
            try:
                path = make_bag(Path(tmp) / f'sample_{compression}.bag',
                                sample_spec(compression, args.frames)).path
            except ValueError as exc:
                print(f'bench_bag_read: error: {exc}', file=sys.stderr)
                return 2
            rows.append((f'generated, ROS1 {compression}', measure(path, args.repeats)))
        for bag in args.bag:
            rows.append((str(bag), measure(bag, args.repeats)))
    print(f'Bag reading, CPU (wall) ms per camera frame, median of {args.repeats} runs\n')
    print('| bag | frames | size MB | index_bags | iter_frames (prefetcher) | both |')
    print('|---|---|---|---|---|---|')
    for name, r in rows:
        print(f'| {name} | {r["frames"]:.0f} | {r["size_mb"]:.2f} | '
              f'{r["index_cpu"]:.1f} ({r["index_wall"]:.1f}) | '
              f'{r["frames_cpu"]:.1f} ({r["frames_wall"]:.1f}) | '
              f'{r["index_cpu"] + r["frames_cpu"]:.1f} |')
    return 0


if __name__ == '__main__':
    sys.exit(main())
