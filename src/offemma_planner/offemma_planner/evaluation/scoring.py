"""Scoring planned paths against the bag's own future motion (plain numpy, no ROS).

Ground truth for a frame stamped t0: the odometry poses at t0 + tau, expressed in the ego frame
at t0 (the SE(2) transform by the pose at t0), linearly interpolated at the times asked for.

Two L2 definitions at a horizon t (1, 2, 3 s):
- point (the main table): the distance between the predicted and the true position at t;
- mean (ST-P3 / OpenEMMA style): the mean of the point distances at the plan's own time
  steps in (0, t].
Their averages over the horizons are the tables' "Avg" columns. A frame fails when it has no
valid plan (no reply, unparseable, timed out, too short, not finite) or its average point L2
is above a threshold (10 m, as in the paper). Frames whose ground truth does not reach the
last horizon, or reaches into a span where the odometry's stamps jumped back (two timelines
interleaved there), are left out of the scores and counted as frames_no_gt with the reason;
every other frame counts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offemma_planner.core.parsing import ParseFailure

DEFAULT_HORIZONS = (1.0, 2.0, 3.0)
DEFAULT_FAILURE_L2_M = 10.0


@dataclass(frozen=True)
class OdometryTrack:
    """Odometry samples sorted by time; yaw unwrapped (continuous) so it interpolates.

    unreliable: (start, end) stamp spans where the source's stamps jumped back, so that the
    sorted samples there mix two timelines; no ground truth is read that touches them.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    yaw_rate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    unreliable: tuple[tuple[float, float], ...] = ()

    def covers(self, start: float, end: float, tolerance: float = 1e-6) -> bool:
        return bool(len(self.t)) and self.t[0] - tolerance <= start and \
            end <= self.t[-1] + tolerance

    def unreliable_in(self, start: float, end: float) -> tuple[float, float] | None:
        """The unreliable span that interpolation over [start, end] would read, if any.

        A span reaches out to the samples on either side of it, since interpolating between
        such a sample and one inside the span mixes the timelines too.
        """
        for low, high in self.unreliable:
            before = self.t[self.t < low]
            after = self.t[self.t > high]
            reach_low = float(before[-1]) if len(before) else low
            reach_high = float(after[0]) if len(after) else high
            if start < reach_high and end > reach_low:
                return low, high
        return None

    def pose_at(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times = np.asarray(times, dtype=float)
        return (np.interp(times, self.t, self.x), np.interp(times, self.t, self.y),
                np.interp(times, self.t, self.yaw))


def ego_ground_truth(track: OdometryTrack, stamp: float, offsets: np.ndarray | Sequence[float]
                     ) -> np.ndarray | None:
    """(n, 2) true positions at stamp + offsets in the ego frame at stamp; None if not covered."""
    offsets = np.asarray(offsets, dtype=float)  # type: ignore[assignment]
    end = stamp + float(offsets.max(initial=0.0))
    if not track.covers(stamp, end) or track.unreliable_in(stamp, end) is not None:
        return None
    x0, y0, yaw0 = (float(v[0]) for v in track.pose_at(np.array([stamp])))
    x, y, _ = track.pose_at(stamp + offsets)
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = x - x0, y - y0
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)


@dataclass(frozen=True)
class Prediction:
    """A plan: positions (n, 2) in the ego frame at `offsets` seconds after the image stamp."""

    offsets: np.ndarray
    xy: np.ndarray

    @classmethod
    def from_steps(cls, xy: np.ndarray | Sequence[Sequence[float]], dt: float) -> Prediction:
        """A plan of points at dt, 2 dt, ... (the origin not included)."""
        points = np.asarray(xy, dtype=float).reshape(-1, 2)
        return cls(offsets=dt * np.arange(1, len(points) + 1), xy=points)

    def at(self, offsets: np.ndarray | Sequence[float]) -> np.ndarray:
        """Positions at `offsets`, linear between steps, from the origin at offset 0."""
        t = np.concatenate([[0.0], self.offsets])
        xy = np.vstack([np.zeros((1, 2)), self.xy])
        offsets = np.asarray(offsets, dtype=float)
        return np.stack([np.interp(offsets, t, xy[:, 0]), np.interp(offsets, t, xy[:, 1])],
                        axis=1)


def horizon_key(prefix: str, horizon: float) -> str:
    return f'{prefix}_{horizon:g}s'


@dataclass(frozen=True)
class ScoringConfig:
    """The horizons L2 is read at (s after the stamp) and the failure threshold (m); checked
    when made, so that a bad replay config fails before a graph starts."""

    horizons: tuple[float, ...] = DEFAULT_HORIZONS
    failure_l2_m: float = DEFAULT_FAILURE_L2_M

    def __post_init__(self) -> None:
        if not self.horizons:
            raise ValueError('scoring horizons_s is empty; give at least one horizon, e.g. '
                             '[1.0, 2.0, 3.0]')
        if not all(math.isfinite(h) and h > 0 for h in self.horizons):
            raise ValueError(f'scoring horizons_s must be positive seconds, got '
                             f'{list(self.horizons)}')
        if len(set(self.horizons)) != len(self.horizons):
            raise ValueError(f'scoring horizons_s has a horizon twice: {list(self.horizons)}')
        if not (math.isfinite(self.failure_l2_m) and self.failure_l2_m > 0):
            raise ValueError(f'scoring failure_l2_m must be a positive number of metres, got '
                             f'{self.failure_l2_m}')


def score_frame(track: OdometryTrack, stamp: float, prediction: Prediction | None,
                failure: str | None = None, config: ScoringConfig | None = None
                ) -> dict[str, Any]:
    """Status (ok | failure | no_gt), failure reason and both L2s of one frame.

    `failure` is why there is no plan (from the planner or the runner); a prediction given
    with a failure is still scored for information, but the frame fails. A no_gt frame says
    why in no_gt_reason.
    """
    config = config or ScoringConfig()
    horizons = np.asarray(config.horizons, dtype=float)
    last = float(horizons.max())
    result: dict[str, Any] = {'status': 'ok', 'failure': failure, 'l2': None, 'l2_mean': None,
                              'l2_avg': None, 'l2_mean_avg': None, 'gt': None,
                              'no_gt_reason': None}
    step_offsets = prediction.offsets if prediction is not None else np.zeros(0)
    gt_offsets = np.union1d(horizons, step_offsets[step_offsets <= last + 1e-9])
    gt = ego_ground_truth(track, stamp, gt_offsets)
    if gt is None:
        result.update(status='no_gt', no_gt_reason=no_gt_reason(track, stamp, last))
        return result
    result['gt'] = {'offsets': gt_offsets.tolist(), 'xy': gt.tolist()}
    if prediction is None or len(prediction.offsets) == 0:
        result.update(status='failure', failure=failure or 'no_plan')
        return result
    if not np.all(np.isfinite(prediction.xy)) or not np.all(np.isfinite(prediction.offsets)):
        result.update(status='failure', failure=failure or 'non_finite_plan')
        return result
    if float(prediction.offsets.max()) < last - 1e-6:
        result.update(status='failure', failure=failure or 'plan_too_short')
        return result
    gt_at = dict(zip(np.round(gt_offsets, 9).tolist(), gt, strict=True))
    point = {}
    mean = {}
    for h in horizons:
        predicted = prediction.at([h])[0]
        point[horizon_key('l2', h)] = float(np.linalg.norm(predicted - gt_at[round(h, 9)]))
        steps = step_offsets[(step_offsets > 1e-9) & (step_offsets <= h + 1e-9)]
        if len(steps) == 0:
            steps = np.array([h])
        errors: list[float] = [
            float(np.linalg.norm(prediction.at([s])[0] - gt_at[round(float(s), 9)]))
            if round(float(s), 9) in gt_at else math.nan for s in steps]
        mean[horizon_key('l2_mean', h)] = float(np.mean(errors))
    result['l2'] = point
    result['l2_mean'] = mean
    result['l2_avg'] = float(np.mean(list(point.values())))
    result['l2_mean_avg'] = float(np.mean(list(mean.values())))
    if failure:
        result['status'] = 'failure'
    elif result['l2_avg'] > config.failure_l2_m:
        result.update(status='failure', failure='l2_above_threshold')
    return result


NO_GT_SHORT = 'odometry_short'
NO_GT_JUMP = 'odometry_jumps_back'


def no_gt_reason(track: OdometryTrack, stamp: float, horizon: float) -> str | None:
    """Why a frame has no ground truth up to stamp + horizon (None when it has).

    odometry_short: the odometry does not cover the window (the bag's start or end);
    odometry_jumps_back: the window reaches into a span where the stamps jumped back.
    """
    if not track.covers(stamp, stamp + horizon):
        return NO_GT_SHORT
    if track.unreliable_in(stamp, stamp + horizon) is not None:
        return NO_GT_JUMP
    return None


def guard_of(reasoning: dict[str, Any] | None) -> dict[str, Any] | None:
    """A frame's plan-guard outcome from its reasoning record (its `guard` field): mode,
    verdict, action, dropped chains, labels state and the reason; None where the planner
    ran without the guard (or the frame had no record)."""
    guard = (reasoning or {}).get('guard')
    if not isinstance(guard, dict) or guard.get('mode') in (None, 'off'):
        return None
    fused = guard.get('fused') or {}
    return {'mode': guard.get('mode'), 'verdict': guard.get('verdict'),
            'action': guard.get('action'), 'dropped_chains': guard.get('dropped_chains'),
            'labels': guard.get('labels'), 'reason': fused.get('reason'),
            'first_unsafe_t_s': fused.get('first_unsafe_t_s')}


def failure_kind(failure: str | None) -> str:
    """The kind of a failure reason: its text before the first ':' ("bad_image: ..." ->
    "bad_image"), so that reasons differing only in detail count together."""
    return str(failure).split(':', 1)[0].strip()


PARSE_FAILURE_MARKERS = (*(f.value for f in ParseFailure), 'parse')


def is_parse_failure(failure: str | None) -> bool:
    """Whether a frame failed because the model's replies could not be parsed into actions.

    The planner's failure reads "no_valid_chain: no_list x3, too_few_pairs x2" when every chain
    failed; backend errors and timeouts are not parse failures.
    """
    if not failure:
        return False
    head, _, reasons = str(failure).partition(':')
    if head.strip() != 'no_valid_chain':
        return head.strip() in PARSE_FAILURE_MARKERS
    names = [part.strip().split(' ')[0] for part in reasons.split(',')]
    return any(name in PARSE_FAILURE_MARKERS for name in names)


def aggregate(records: Iterable[dict[str, Any]], config: ScoringConfig | None = None
              ) -> dict[str, Any]:
    """The report's numbers from frame records (score_frame's fields plus `index`).

    L2 columns average the scored frames that did not fail (as the paper reports them);
    l2_all_plans_avg also includes failed frames that had a plan (above the threshold).
    """
    config = config or ScoringConfig()
    frames = list(records)
    scored = [r for r in frames if r.get('status') != 'no_gt']
    ok = [r for r in scored if r.get('status') == 'ok']
    failures = [r for r in scored if r.get('status') == 'failure']
    with_plan = [r for r in scored if r.get('l2_avg') is not None]
    out: dict[str, Any] = {
        'frames_total': len(frames),
        'frames_scored': len(scored),
        'frames_no_gt': len(frames) - len(scored),
        'frames_ok': len(ok),
        'failures': len(failures),
        'failure_rate': (len(failures) / len(scored)) if scored else None,
        'parse_failures': sum(is_parse_failure(r.get('failure')) for r in failures),
        'timeouts': sum(str(r.get('failure')) == 'timeout' for r in failures),
        'failure_reasons': _count(str(r.get('failure')) for r in failures),
        'failure_kinds': _count(failure_kind(r.get('failure')) for r in failures),
        'no_gt_reasons': _count(str(r.get('no_gt_reason') or NO_GT_SHORT)
                                for r in frames if r.get('status') == 'no_gt'),
        'failure_l2_m': config.failure_l2_m,
        'horizons_s': list(config.horizons),
    }
    for prefix, field_name in (('l2', 'l2'), ('l2_mean', 'l2_mean')):
        for h in config.horizons:
            key = horizon_key(prefix, h)
            values = [r[field_name][key] for r in ok]
            out[key] = float(np.mean(values)) if values else None
    guarded = [r['guard'] for r in frames if r.get('guard')]
    out['guard_frames'] = len(guarded)
    out['guard_unsafe'] = sum(g.get('verdict') == 'unsafe' for g in guarded)
    out['guard_unseen'] = sum(g.get('verdict') == 'unseen' for g in guarded)
    out['guard_stopped'] = sum(g.get('action') == 'stop' for g in guarded)
    out['l2_avg'] = _mean(r['l2_avg'] for r in ok)
    out['l2_mean_avg'] = _mean(r['l2_mean_avg'] for r in ok)
    out['l2_all_plans_avg'] = _mean(r['l2_avg'] for r in with_plan)
    return out


def _mean(values: Iterable[float]) -> float | None:
    items = list(values)
    return float(np.mean(items)) if items else None


def _count(items: Iterable[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item] = counts.get(item, 0) + 1
    return dict(sorted(counts.items()))
