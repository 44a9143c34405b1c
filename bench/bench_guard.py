"""The plan guard's cost per frame at 1920x1200 labels: the memory updated, the obstacles
tracked, N chains and the fused path checked against both.

A hand-made labels image (sky, grass, a dirt track, puddles, a tree line and an obstacle
block, painted in ground coordinates through the RELLIS camera) and a plan of N chains of
speed/curvature answers scattered around a gentle curve. Each frame the vehicle's odometry
pose moves 0.3 m on (10 Hz at 3 m/s) while the labels stay the same, so the obstacle block
moves with the vehicle: a tracked mover every frame, the dearer case for the motion check.
Each row times memory.update and guard_plan (check the N chains and the fused path against
the labels and the memory, and what the mode does with them) per frame; the figures are the
median, over several runs, of each run's median (and 90th percentile), in ms. --no-memory
times guard_plan alone, as before the memory.

    .venv/bin/python bench/bench_guard.py [--frames 300] [--runs 5] [--samples 5]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

import numpy as np

from offemma_msgs_py.legend import load_legend
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.core.cot_sc import fuse_cot_sc
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.guard.memory import Pose2D, TraversabilityMemory
from offemma_planner.guard.plan_guard import GuardMode, PlanGuard, load_guard_config
from offemma_planner.planning.guarded_plan import guard_plan
from offemma_planner.planning.planner import ChainResult, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig

SKY, GRASS, DIRT, PUDDLE, NON_TRAVERSABLE, OBSTACLE = 1, 2, 3, 4, 6, 7


def scene_labels(camera: CameraModel) -> np.ndarray:
    """A trail scene's label ids, painted on the flat ground the camera sees."""
    x, y, on_ground = ground_under_pixels(camera)
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    track = on_ground & (np.abs(y - 0.01 * x * x) < 1.8)
    labels[track] = DIRT
    labels[track & (np.hypot(x - 12.0, y - 1.0) < 0.8)] = PUDDLE
    labels[on_ground & (np.abs(y) > 9.0)] = NON_TRAVERSABLE
    labels[on_ground & (x > 15.0) & (x < 16.0) & (y > -2.5) & (y < -0.5)] = OBSTACLE
    return labels


def make_plan(samples: int, rng: np.random.Generator) -> PlanResult:
    chains = []
    for i in range(samples):
        actions = [(3.0 + rng.normal(0, 0.3), 0.02 + rng.normal(0, 0.03)) for _ in range(5)]
        chains.append(ChainResult(index=i, text='', actions=tuple(actions),
                                  trajectory=integrate_actions(actions, 1.0), failure=None,
                                  kept=True, kept_fraction=1.0))
    fused = fuse_cot_sc([c.trajectory for c in chains])  # type: ignore[misc]
    return PlanResult(stamp=0.0, trajectory=fused, chains=chains, failure=None,
                      timings_ms={}, backend='bench', model='bench', method='cot-sc',
                      samples=samples, prompt_hash='', fusion_rule='sigma', dt_s=1.0)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]


def time_mode(mode: GuardMode, guard: PlanGuard, labels: np.ndarray, camera: CameraModel, *,
              plans: list[PlanResult], config: PlannerConfig, use_memory: bool
              ) -> tuple[float, float, float, float, str]:
    """(median wall ms, p90 wall ms, median CPU ms of this thread, median memory-update ms,
    verdict counts) of memory.update and guard_plan over the plans."""
    times, cpu, updates = [], [], []
    verdicts: dict[str, int] = {}
    memory = TraversabilityMemory(guard) if use_memory else None
    for index, plan in enumerate(plans):
        t0, c0 = time.perf_counter(), time.thread_time()
        view = None
        if memory is not None:
            memory.update(labels, camera, Pose2D(0.3 * index, 0.0, 0.0), 0.1 * index)
            view = memory.view()
        t1 = time.perf_counter()
        guarded = guard_plan(plan, guard, mode, labels=labels, camera=camera, config=config,
                             memory=view)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
        updates.append((t1 - t0) * 1e3)
        key = guarded.verdict.value if guarded.verdict is not None else 'off'
        verdicts[key] = verdicts.get(key, 0) + 1
    counts = ', '.join(f'{k} {v}' for k, v in sorted(verdicts.items()))
    return (statistics.median(times), percentile(times, 0.9), statistics.median(cpu),
            statistics.median(updates), counts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=300, help='plans per run')
    parser.add_argument('--runs', type=int, default=5, help='runs; the median is printed')
    parser.add_argument('--samples', type=int, default=5, help='N chains per plan')
    parser.add_argument('--width', type=int, default=1920)
    parser.add_argument('--height', type=int, default=1200)
    parser.add_argument('--no-memory', action='store_true',
                        help='guard_plan alone, without the memory and the tracker')
    args = parser.parse_args()
    camera = CameraModel.from_mount(load_guard_config().camera_mount,
                                    CameraModel.rellis(args.width, args.height))
    labels = scene_labels(camera)
    guard = PlanGuard(load_guard_config(), load_legend())
    config = PlannerConfig(method='cot-sc', samples=args.samples)
    rng = np.random.default_rng(0)
    plans = [make_plan(args.samples, rng) for _ in range(args.frames)]
    modes = [GuardMode.REPORT, GuardMode.CHAINS, GuardMode.STOP, GuardMode.STEER]
    what = 'labels only' if args.no_memory else 'memory update, tracking, labels and memory'
    print(f'# plan guard per frame ({what}), {args.width}x{args.height} labels, N = '
          f'{args.samples} chains + the fused path; median of {args.runs} runs of '
          f'{args.frames} frames; '
          f'{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, '
          f'load avg {os.getloadavg()[0]:.1f}, Python {platform.python_version()}')
    print('| guard.mode | median ms | p90 ms | CPU ms | memory update ms | '
          'fused verdicts (last run) |')
    print('|---|---|---|---|---|---|')
    # The modes take turns within each run, so that a change in the machine's load falls on
    # all of them alike.
    runs: dict[GuardMode, list[tuple[float, float, float, float, str]]] = {
        m: [] for m in modes}
    for _ in range(args.runs):
        for mode in modes:
            runs[mode].append(time_mode(mode, guard, labels, camera, plans=plans,
                                        config=config, use_memory=not args.no_memory))
    for mode in modes:
        median = statistics.median(r[0] for r in runs[mode])
        p90 = statistics.median(r[1] for r in runs[mode])
        cpu = statistics.median(r[2] for r in runs[mode])
        update = statistics.median(r[3] for r in runs[mode])
        print(f'| {mode.value} | {median:.3f} | {p90:.3f} | {cpu:.3f} | {update:.3f} | '
              f'{runs[mode][-1][4]} |')
    print('(target: at most 5 ms per frame, wall; CPU ms is the time this thread ran, which '
          'other jobs on the machine do not add to; chains also re-fuses when it drops a chain, '
          'steer also checks its fan when no chain is safe)')


if __name__ == '__main__':
    main()
