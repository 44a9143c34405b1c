"""The planner's own cost per frame, with the model taken out.

A backend that returns pre-made replies instantly stands in for the model, so what is timed
is the planner core: prompt building, parsing N replies, integrating them, COT-SC fusion
(plus, as its own row, the ego history from a buffer of 30 s of 50 Hz odometry). The chained
methods (openemma: 4 calls, lightemma: 3) also pay for building each call's prompt from the
earlier answers and for asking the backend once per call. Prints the median (and 90th
percentile) over many frames, in milliseconds.

    .venv/bin/python bench/bench_planner_overhead.py [--frames 2000] [--samples 5]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

# No ROS is used here, but keep any accidental DDS traffic local and in its own domain.
os.environ.setdefault('ROS_DOMAIN_ID', '87')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np

from offemma_msgs_py import EgoState
from offemma_planner import OdometryBuffer, Planner, PlannerConfig
from offemma_planner.backends import GenerationRequest
from offemma_planner.planning.planner import TIMING_KEYS

REASONING = """**Step 1. Scene description**
The vehicle is on a brown dirt track through green grass; purple trees line both sides and a
cyan puddle lies ahead on the right. The track bends gently to the left about 15 m ahead.

**Step 2. Object description**
- Puddle: right of centre, near; drivable slowly but there is dry ground on the left.
- Trees: left and right, far; they bound the track and do not block it.
No people or vehicles are visible.

**Step 3. Intention description**
Keep to the dirt track, ease slightly left to pass the puddle, and hold a moderate speed.

**Step 4. Driving action prediction**
The history shows 2.0 m/s and a small left curvature, so:
"""


#: What a chained method's description calls answer (about 400 characters each).
DESCRIPTION = ('The vehicle is on a brown dirt track through green grass. Purple trees line both '
               'sides; a cyan puddle lies ahead on the right, about 8 m away. The track bends '
               'gently to the left 15 m ahead, and dry ground continues on the left of the '
               'puddle. Nothing moves. The slope is flat and the ground looks firm, apart from '
               'the wet patch around the puddle, which should be passed slowly or avoided.')


def make_replies(samples: int, horizon: int, rng: np.random.Generator) -> list[str]:
    replies = []
    for _ in range(samples):
        pairs = ', '.join(f'({2.0 + rng.normal(0, 0.2):.2f}, {0.02 + rng.normal(0, 0.01):.3f})'
                          for _ in range(horizon))
        replies.append(REASONING + f'[{pairs}]')
    return replies


class InstantBackend:
    """Pre-made replies, no model: isolates the planner's overhead. A chained method's
    description calls get DESCRIPTION, its actions call the replies."""

    name = 'instant'
    model = 'pre-made'

    def __init__(self, replies: list[str], actions_call: str = '') -> None:
        self.replies = replies
        self.actions_call = actions_call

    def generate(self, request: GenerationRequest) -> list[str]:
        if request.call != self.actions_call:
            return [DESCRIPTION] * request.samples
        first = request.first_chain
        return self.replies[first:first + request.samples]

    def close(self) -> None:
        """Nothing to release."""


def odometry(seconds: float = 30.0, rate_hz: float = 50.0) -> list[EgoState]:
    return [EgoState(stamp=i / rate_hz, x=0.0, y=0.0, yaw=0.0, speed=2.0, yaw_rate=0.04)
            for i in range(int(seconds * rate_hz) + 1)]


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, math.ceil(q * len(ordered)) - 1)]


def run(frames: int, config: PlannerConfig) -> dict[str, list[float]]:
    rng = np.random.default_rng(0)
    replies = make_replies(config.effective_samples, config.horizon_steps, rng)
    backend = InstantBackend(replies)
    planner = Planner(config, backend)
    if planner.method.chained:
        backend.actions_call = planner.method.actions
    states = odometry()
    buffer = OdometryBuffer(duration_s=config.history_buffer_s)
    buffer.extend(states)
    image = np.zeros((240, 320, 3), dtype=np.uint8)
    stamp = states[-1].stamp
    times: dict[str, list[float]] = {}
    for frame in range(frames):
        t0 = time.perf_counter()
        history = buffer.history(stamp, config.history_step_s, config.history_steps,
                                 config.history_min_speed_mps)
        history_ms = (time.perf_counter() - t0) * 1e3
        # later and later stamps, so that openemma carries its intent from frame to frame
        result = planner.plan([image], history, stamp + frame * 1e-6)
        if result.failure is not None:
            raise SystemExit(f'benchmark frame failed: {result.failure}')
        times.setdefault('history (30 s buffer)', []).append(history_ms)
        for key, value in result.timings_ms.items():
            times.setdefault(key, []).append(value)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--frames', type=int, default=2000)
    parser.add_argument('--samples', type=int, default=5)
    args = parser.parse_args()
    setups = [
        (f'cot-sc N={args.samples} sigma',
         PlannerConfig(method='cot-sc', samples=args.samples, fusion_rule='sigma')),
        (f'cot-sc N={args.samples} robust',
         PlannerConfig(method='cot-sc', samples=args.samples, fusion_rule='robust')),
        ('zero-shot N=1', PlannerConfig(method='zero-shot')),
        ('openemma N=1 (4 calls)', PlannerConfig(method='openemma')),
        ('lightemma N=1 (3 calls)', PlannerConfig(method='lightemma')),
    ]
    keys = ['history (30 s buffer)', *TIMING_KEYS]
    print(f'# planner overhead per frame, ms (median / p90 of {args.frames} frames); '
          f'{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, '
          f'Python {platform.python_version()}')
    print('| step | ' + ' | '.join(name for name, _ in setups) + ' |')
    print('|---|' + '---|' * len(setups))
    results = [run(args.frames, config) for _, config in setups]
    for key in keys:
        cells = [f'{statistics.median(r[key]):.3f} / {percentile(r[key], 0.9):.3f}'
                 for r in results]
        print(f'| {key} | ' + ' | '.join(cells) + ' |')
    print('(generate is the instant stand-in backend; total excludes the history row)')


if __name__ == '__main__':
    main()
