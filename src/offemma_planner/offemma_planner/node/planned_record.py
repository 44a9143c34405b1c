"""The reasoning record planner_node publishes for a frame, ROS-free.

PlanResult.to_record is the planner's part; the node adds what only it knows: the guard's
verdicts, the ego history the frame was planned on, and its own timings. A frame that never
reached the planner (skipped, a bad image, an exception) gets a record of the same layout
with trajectory null and `failure` saying why, so that every frame the node handles is
accounted for in the same stream (docs/nodes.md).
"""

from __future__ import annotations

from typing import Any

from offemma_planner.core.history import EgoHistory
from offemma_planner.planning.guarded_plan import GuardedPlan
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig

#: `failure` of a plan finished after a plan of a newer frame was published.
STALE_FAILURE = 'stale: a plan for a newer frame was already published'


def history_record(history: EgoHistory) -> dict[str, Any]:
    """The record's `history`: the samples the model was shown."""
    return {'times': list(history.times), 'speeds': list(history.speeds),
            'curvatures': list(history.curvatures), 'complete': history.complete}


def planned_record(guarded: GuardedPlan, history: EgoHistory, cfg: PlannerConfig, *,
                   latency_ms: float, waited_ms: float) -> dict[str, Any]:
    """The record of a planned frame: the guarded plan's, with `guard`, `history` and `node`
    (latency_ms: the planner's call; waited_ms: from receipt to the record, latency
    included, so that wait_ms is the time the frame spent waiting)."""
    record = guarded.plan.to_record(cfg.base_frame)
    record['guard'] = guarded.to_record()
    record['history'] = history_record(history)
    record['node'] = {'latency_ms': latency_ms, 'wait_ms': waited_ms - latency_ms,
                      'visual_prompt': cfg.visual_prompt}
    return record


def mark_stale(record: dict[str, Any]) -> dict[str, Any]:
    """The record of a plan that is not published because a newer frame's was."""
    record['trajectory'] = None
    record['failure'] = STALE_FAILURE
    return record


def not_planned_record(planner: Planner, stamp: float, failure: str) -> dict[str, Any]:
    """The record of a frame the planner did not plan; failure says why."""
    record = planner.not_planned(stamp, failure).to_record(planner.config.base_frame)
    record['node'] = {'visual_prompt': planner.config.visual_prompt}
    return record
