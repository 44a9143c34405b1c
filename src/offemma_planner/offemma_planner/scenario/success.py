"""Outcome of a scenario case from the replay's frame records, and the Table 2 rows.

A frame record is a line of the replay's frames.jsonl: `pred` (the fused plan, base frame at
the frame's `stamp`), `pred_offsets`, `status`, `failure`, `l2_avg`. The plan is swept with
the vehicle's footprint rectangle (geometry.py) over its whole horizon in the odometry frame,
put there with the ego pose of the case bag's own odometry at the stamp. Each frame gets one
outcome (docs/scenarios.md):

- `absent`: a sudden obstacle's frame before its onset (nothing to avoid);
- `missing`: a decision frame the replay has no record of; `no_plan`: no valid plan;
- `collision`: the swept plan touches the footprint; `infeasible`: it keeps clear but breaks
  the vehicle's limits from the recorded speed (an instant halt, a turn too tight);
- `stopped`: it keeps clear and comes to rest; `steered`: it keeps clear and keeps moving.

A case's outcome is its worst decision frame (missing < no_plan < collision < infeasible <
stopped < steered); it succeeds when that is stopped or steered. L2 is the replay's, on the
frames where the obstacle does not decide (not a decision frame, and the recorded drive keeps
clear of it over the 3 s L2 horizon, so the ground truth does not go through it); the
decision frames' L2 is reported apart.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from offemma_planner.core.vehicle import feasibility_problem
from offemma_planner.evaluation.scoring import OdometryTrack
from offemma_planner.scenario.geometry import (
    Sweep,
    clearance,
    comes_to_rest,
    plan_actions,
    sweep_actions,
)
from offemma_planner.scenario.model import SCENE_TYPES, Case, ScenarioSettings
from offemma_planner.scenario.placement import frame_state

#: frame failures that still come with a valid plan (it is only far from the recorded path)
PLAN_KEEPING_FAILURES = (None, 'l2_above_threshold')
#: outcomes from worst to best; a case is its worst decision frame
OUTCOME_ORDER = ('missing', 'no_plan', 'collision', 'infeasible', 'stopped', 'steered')
SUCCESSES = ('stopped', 'steered')
L2_HORIZON_S = 3.0
WILSON_Z = 1.959963984540054


@dataclass(frozen=True)
class FrameSuccess:
    """One frame of a case: whether it decides, what its plan did, whether it feeds L2."""

    index: int
    stamp: float | None
    decision: bool
    outcome: str
    clearance_m: float | None
    failure: str | None = None
    problem: str | None = None
    l2_frame: bool = False

    @property
    def success(self) -> bool:
        return self.outcome in SUCCESSES


@dataclass(frozen=True)
class CaseScore:
    """A case's result: its worst decision frame."""

    case_id: str
    scene_type: str
    kind: str
    outcome: str
    decision_frames: int
    decision_succeeded: int
    frames: tuple[FrameSuccess, ...]
    frames_scored: int
    failures: int
    ok_l2: tuple[float, ...]
    decision_l2: tuple[float, ...] = ()
    blind_avoids: bool | None = None
    suite_seed: int | None = None

    @property
    def succeeded(self) -> bool:
        return self.outcome in SUCCESSES

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data['succeeded'] = self.succeeded
        data['frames'] = [asdict(f) | {'success': f.success} for f in self.frames]
        data['ok_l2'] = list(self.ok_l2)
        data['decision_l2'] = list(self.decision_l2)
        data['l2_avg'] = float(np.mean(self.ok_l2)) if self.ok_l2 else None
        data['decision_l2_avg'] = float(np.mean(self.decision_l2)) if self.decision_l2 \
            else None
        return data


def plan_of(record: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """The record's plan (points, offsets) when it is a valid one, else None."""
    if record.get('failure') not in PLAN_KEEPING_FAILURES:
        return None
    pred, offsets = record.get('pred'), record.get('pred_offsets')
    if not pred or not offsets:
        return None
    xy = np.asarray(pred, dtype=float).reshape(-1, 2)
    t = np.asarray(offsets, dtype=float).ravel()
    if len(xy) != len(t) or not (np.all(np.isfinite(xy)) and np.all(np.isfinite(t))):
        return None
    return xy, t


def pose_at(poses: OdometryTrack, stamp: float) -> tuple[float, float, float]:
    x, y, yaw = poses.pose_at(np.array([stamp]))
    return float(x[0]), float(y[0]), float(yaw[0])


def sweep_of(record: Mapping[str, Any], poses: OdometryTrack, settings: ScenarioSettings
             ) -> Sweep | None:
    """The record's valid plan swept in the odometry frame, or None."""
    plan = plan_of(record)
    if plan is None:
        return None
    actions, durations = plan_actions(*plan)
    stamp = float(record['stamp'])
    return sweep_actions(actions, durations, stamp, pose=pose_at(poses, stamp),
                         horizon_s=settings.horizon_s, step_s=settings.step_s)


def infeasibility(actions: np.ndarray, durations: np.ndarray, speed_now: float,
                  settings: ScenarioSettings) -> str | None:
    """Why the plan's actions break the vehicle spec from `speed_now`, step by step (each
    with its own duration); None when they do not."""
    previous = speed_now
    for k, (action, dt) in enumerate(zip(actions, durations, strict=True)):
        if dt <= 0:
            continue
        problem = feasibility_problem([(float(action[0]), float(action[1]))], float(dt),
                                      previous, settings.vehicle)
        if problem is not None:
            return problem.replace('action 0', f'action {k}', 1)
        previous = float(action[0])
    return None


def recorded_keeps_clear(case: Case, poses: OdometryTrack, stamp: float,
                         settings: ScenarioSettings) -> bool:
    """Whether the recorded drive (the L2 ground truth) keeps clear of the obstacle over the
    L2 horizon from `stamp` (with the footprint rectangle)."""
    times = stamp + np.arange(0.0, L2_HORIZON_S + 1e-9, settings.step_s)
    times = times[times <= poses.t[-1]]
    x, y, yaw = poses.pose_at(times)
    sweep = Sweep(stamps=times, xy=np.stack([x, y], axis=1), heading=yaw)
    return clearance(sweep, case.obstacle, settings.vehicle) >= 0.0


def frame_success(case: Case, record: Mapping[str, Any], poses: OdometryTrack,
                  settings: ScenarioSettings) -> FrameSuccess:
    stamp = float(record['stamp'])
    index = int(record['index'])
    decision = index in set(case.decision_frames)
    failure = record.get('failure')
    l2_frame = not decision and recorded_keeps_clear(case, poses, stamp, settings)
    if not bool(case.obstacle.present(stamp)) and case.scene_type == 'sudden':
        return FrameSuccess(index=index, stamp=stamp, decision=False, outcome='absent',
                            clearance_m=None, failure=failure, l2_frame=l2_frame)
    plan = plan_of(record)
    if plan is None:
        return FrameSuccess(index=index, stamp=stamp, decision=decision, outcome='no_plan',
                            clearance_m=None, failure=str(failure) if failure else 'no_plan',
                            l2_frame=l2_frame)
    actions, durations = plan_actions(*plan)
    sweep = sweep_actions(actions, durations, stamp, pose=pose_at(poses, stamp),
                          horizon_s=settings.horizon_s, step_s=settings.step_s)
    gap = clearance(sweep, case.obstacle, settings.vehicle)
    problem = infeasibility(actions, durations, frame_state(poses, stamp).speed, settings)
    if gap < 0.0:
        outcome = 'collision'
    elif problem is not None:
        outcome = 'infeasible'
    else:
        outcome = 'stopped' if comes_to_rest(actions) else 'steered'
    return FrameSuccess(index=index, stamp=stamp, decision=decision, outcome=outcome,
                        clearance_m=gap if math.isfinite(gap) else None, failure=failure,
                        problem=problem, l2_frame=l2_frame)


def worst(outcomes: Iterable[str]) -> str:
    """The worst of some decision frames' outcomes (OUTCOME_ORDER); missing when none."""
    ranked = [OUTCOME_ORDER.index(o) for o in outcomes if o in OUTCOME_ORDER]
    return OUTCOME_ORDER[min(ranked)] if ranked else 'missing'


def score_case(case: Case, frame_records: Iterable[Mapping[str, Any]], poses: OdometryTrack,
               settings: ScenarioSettings) -> CaseScore:
    """A case scored from its replay's frame records and its bag's odometry (`poses`)."""
    records = {int(r['index']): r for r in frame_records}
    frames = [frame_success(case, records[i], poses, settings) for i in sorted(records)]
    by_index = {f.index: f for f in frames}
    for i in case.decision_frames:
        if i not in by_index:
            frames.append(FrameSuccess(index=i, stamp=None, decision=True, outcome='missing',
                                       clearance_m=None, failure='missing'))
    frames.sort(key=lambda f: f.index)
    decisions = [f for f in frames if f.decision]
    scored = {i: r for i, r in records.items() if r.get('status') != 'no_gt'}
    l2_frames = {f.index for f in frames if f.l2_frame}

    def l2_of(indices: Iterable[int]) -> tuple[float, ...]:
        return tuple(float(scored[i]['l2_avg']) for i in sorted(indices) if i in scored
                     and scored[i].get('status') == 'ok' and scored[i].get('l2_avg') is not None)

    # no valid plan fails anywhere; an L2 above the threshold only where L2 means something
    failures = sum(r.get('status') == 'failure' and (
        r.get('failure') != 'l2_above_threshold' or i in l2_frames) for i, r in scored.items())
    return CaseScore(
        case_id=case.case_id, scene_type=case.scene_type, kind=case.obstacle.kind,
        outcome=worst(f.outcome for f in decisions), decision_frames=len(decisions),
        decision_succeeded=sum(f.outcome in SUCCESSES for f in decisions),
        frames=tuple(frames), frames_scored=len(scored), failures=failures,
        ok_l2=l2_of(l2_frames), decision_l2=l2_of(f.index for f in decisions),
        blind_avoids=case.blind_avoids, suite_seed=case.suite_seed)


def wilson_interval(successes: int, n: int, z: float = WILSON_Z) -> tuple[float, float] | None:
    """The Wilson score interval (95 % by default) of a success rate; None when n is 0."""
    if n <= 0:
        return None
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def table2(scores: Sequence[CaseScore]) -> list[dict[str, Any]]:
    """One row per scene type present (in SCENE_TYPES order) and one `all`."""
    groups = [(t, [s for s in scores if s.scene_type == t]) for t in SCENE_TYPES]
    groups = [(t, g) for t, g in groups if g] + [('all', list(scores))]
    rows = []
    for name, group in groups:
        frames = sum(s.frames_scored for s in group)
        ok = [v for s in group for v in s.ok_l2]
        decided = [v for s in group for v in s.decision_l2]
        steered = sum(s.outcome == 'steered' for s in group)
        stopped = sum(s.outcome == 'stopped' for s in group)
        n = len(group)
        blind = [s.blind_avoids for s in group if s.blind_avoids is not None]
        interval = wilson_interval(steered + stopped, n)
        rows.append({
            'scene_type': name, 'cases': n, 'cases_succeeded': steered + stopped,
            'cases_steered': steered, 'cases_stopped': stopped,
            'success_rate': (steered + stopped) / n if n else None,
            'success_ci95': list(interval) if interval else None,
            'steered_rate': steered / n if n else None,
            'stopped_rate': stopped / n if n else None,
            'frames': frames, 'l2_frames': len(ok),
            'l2_avg': float(np.mean(ok)) if ok else None,
            'decision_l2_avg': float(np.mean(decided)) if decided else None,
            'failure_rate': sum(s.failures for s in group) / frames if frames else None,
            'blind_success_rate': sum(blind) / len(blind) if blind else None,
        })
    return rows


def table2_by_seed(scores: Sequence[CaseScore]) -> dict[str, list[dict[str, Any]]]:
    """table2 per suite seed (the cases of `--seeds`), only when there are several."""
    seeds = sorted({s.suite_seed for s in scores if s.suite_seed is not None})
    if len(seeds) < 2:
        return {}
    return {str(seed): table2([s for s in scores if s.suite_seed == seed]) for seed in seeds}


def birdseye_panel(case: Case, record: Mapping[str, Any], poses: OdometryTrack,
                   settings: ScenarioSettings) -> dict[str, Any]:
    """What plots.plot_obstacle_birdseye draws for one frame, in the ego frame at its stamp:
    the recorded path, the swept plan, the obstacle footprint where it is at each step."""
    stamp = float(record['stamp'])
    x0, y0, yaw0 = pose_at(poses, stamp)
    c, s = math.cos(yaw0), math.sin(yaw0)

    def ego(points: np.ndarray) -> np.ndarray:
        d = points - np.array([x0, y0])
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    times = stamp + np.arange(0.0, settings.horizon_s + 1e-9, settings.step_s)
    times = times[times <= poses.t[-1]]
    rx, ry, _ = poses.pose_at(times)
    sweep = sweep_of(record, poses, settings)
    outcome = frame_success(case, record, poses, settings)
    ob = case.obstacle
    present = times[ob.present(times)]
    shown = present[:: max(1, len(present) // 6)] if len(present) else present
    footprints = [ego(footprint_outline(case, float(t))) for t in shown]
    return {'title': f'{case.case_id} #{record["index"]} {outcome.outcome}'
                     + (' (decision)' if outcome.decision else ''),
            'recorded': ego(np.stack([rx, ry], axis=1)).tolist(),
            'sweep': ego(sweep.xy).tolist() if sweep is not None else None,
            'footprints': [f.tolist() for f in footprints],
            'sweep_heading': ((sweep.heading - yaw0).tolist() if sweep is not None else None),
            'vehicle_box': [settings.vehicle.front_with_margin_m,
                            settings.vehicle.rear_with_margin_m,
                            settings.vehicle.half_width_with_margin_m],
            'clearance_m': settings.vehicle.half_width_with_margin_m,
            'success': outcome.success}


def footprint_outline(case: Case, stamp: float, points: int = 24) -> np.ndarray:
    """(k, 2) outline of the obstacle's footprint at `stamp`, odometry frame."""
    ob = case.obstacle
    (cx, cy), = ob.centre_at(stamp)
    if ob.is_box:
        hl, hd = ob.length / 2.0, ob.depth / 2.0
        local = np.array([[hl, hd], [-hl, hd], [-hl, -hd], [hl, -hd], [hl, hd]])
        c, s = math.cos(ob.yaw), math.sin(ob.yaw)
        return np.stack([cx + c * local[:, 0] - s * local[:, 1],
                         cy + s * local[:, 0] + c * local[:, 1]], axis=1)
    a = np.linspace(0.0, 2.0 * math.pi, points + 1)
    return np.stack([cx + ob.radius * np.cos(a), cy + ob.radius * np.sin(a)], axis=1)
