"""Success of a scenario case from the replay's frame records, and the Table 2 rows.

A frame record is a line of the replay's frames.jsonl: `pred` (the fused plan, base frame at
the frame's `stamp`), `pred_offsets`, `status`, `failure`, `l2_avg`. The plan is swept with
the vehicle's footprint (geometry.py) in the odometry frame, put there with the ego pose of
the case bag's own odometry at the stamp. A frame succeeds when it has a valid plan and that
plan keeps clear; a frame with no valid plan (no reply, unparseable, timed out, too short,
not finite) is a failure, never a success, and so is a decision frame the replay has no
record of. A case succeeds when every one of its decision frames does. L2 and the failure
rate are the replay's own, over all scored frames of the cases (not only decision frames).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from offemma_planner.evaluation.scoring import OdometryTrack
from offemma_planner.scenario.geometry import Sweep, clearance, is_decision_frame, sweep_plan
from offemma_planner.scenario.model import SCENE_TYPES, Case, ScenarioSettings

#: frame failures that still come with a valid plan (it is only far from the recorded path)
PLAN_KEEPING_FAILURES = (None, 'l2_above_threshold')


@dataclass(frozen=True)
class FrameSuccess:
    """One frame of a case: whether it had to avoid, what its plan did.

    outcome: clear | collision | no_plan (no valid plan) | missing (no record)."""

    index: int
    stamp: float | None
    decision: bool
    outcome: str
    clearance_m: float | None
    failure: str | None = None

    @property
    def success(self) -> bool:
        return self.outcome == 'clear'


@dataclass(frozen=True)
class CaseScore:
    """A case's result: succeeded when all its decision frames did."""

    case_id: str
    scene_type: str
    kind: str
    succeeded: bool
    decision_frames: int
    decision_succeeded: int
    frames: tuple[FrameSuccess, ...]
    frames_scored: int
    failures: int
    ok_l2: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data['frames'] = [asdict(f) | {'success': f.success} for f in self.frames]
        data['ok_l2'] = list(self.ok_l2)
        data['l2_avg'] = float(np.mean(self.ok_l2)) if self.ok_l2 else None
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
    stamp = float(record['stamp'])
    return sweep_plan(plan[0], plan[1], stamp, pose=pose_at(poses, stamp),
                      horizon_s=settings.horizon_s, step_s=settings.step_s)


def frame_success(case: Case, record: Mapping[str, Any], poses: OdometryTrack,
                  settings: ScenarioSettings) -> FrameSuccess:
    stamp = float(record['stamp'])
    decision = is_decision_frame(case, stamp, settings.horizon_s)
    sweep = sweep_of(record, poses, settings)
    failure = record.get('failure')
    if sweep is None:
        return FrameSuccess(index=int(record['index']), stamp=stamp, decision=decision,
                            outcome='no_plan', clearance_m=None,
                            failure=str(failure) if failure else 'no_plan')
    gap = clearance(sweep, case.obstacle, settings.clearance_m)
    return FrameSuccess(index=int(record['index']), stamp=stamp, decision=decision,
                        outcome='clear' if gap >= 0.0 else 'collision',
                        clearance_m=gap if math.isfinite(gap) else None, failure=failure)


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
    # the manifest's decision frames are the ones that count; a record's own view agrees
    # unless the replay's frame ordinals are not the case bag's
    decisions = [f for f in frames if f.index in set(case.decision_frames)]
    scored = [r for r in records.values() if r.get('status') != 'no_gt']
    ok = tuple(float(r['l2_avg']) for r in scored
               if r.get('status') == 'ok' and r.get('l2_avg') is not None)
    return CaseScore(
        case_id=case.case_id, scene_type=case.scene_type, kind=case.obstacle.kind,
        succeeded=bool(decisions) and all(f.success for f in decisions),
        decision_frames=len(decisions), decision_succeeded=sum(f.success for f in decisions),
        frames=tuple(frames), frames_scored=len(scored),
        failures=sum(r.get('status') == 'failure' for r in scored), ok_l2=ok)


def table2(scores: Sequence[CaseScore]) -> list[dict[str, Any]]:
    """One row per scene type present (in SCENE_TYPES order) and one `all`."""
    groups = [(t, [s for s in scores if s.scene_type == t]) for t in SCENE_TYPES]
    groups = [(t, g) for t, g in groups if g] + [('all', list(scores))]
    rows = []
    for name, group in groups:
        frames = sum(s.frames_scored for s in group)
        ok = [v for s in group for v in s.ok_l2]
        succeeded = sum(s.succeeded for s in group)
        rows.append({
            'scene_type': name, 'cases': len(group), 'cases_succeeded': succeeded,
            'success_rate': succeeded / len(group) if group else None, 'frames': frames,
            'l2_avg': float(np.mean(ok)) if ok else None,
            'failure_rate': sum(s.failures for s in group) / frames if frames else None,
        })
    return rows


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
            'clearance_m': settings.clearance_m, 'success': outcome.success}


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
