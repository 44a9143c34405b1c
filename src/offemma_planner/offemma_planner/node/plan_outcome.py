"""What becomes of a frame planner_node has planned, ROS-free: published, stale or discarded.

A plan finishes while the world went on: time may have restarted since its frame arrived
(a bag replayed again), or, with one frame in flight, a newer frame's plan may already be
out. settle() decides under the node's lock and does the bookkeeping that goes with the
decision; the node then publishes, or publishes only the record, or nothing.
plan_problems() says what the node logs of a published plan.
"""

from __future__ import annotations

import enum

from offemma_planner.node.frame_slot import Frame
from offemma_planner.node.stats import NodeStats
from offemma_planner.node.timeline import TimelineGuard
from offemma_planner.planning.guarded_plan import GuardedPlan, GuardTally


class Outcome(enum.Enum):
    """What the node publishes of a planned frame."""

    PUBLISHED = 'published'    # the path, the chains and the record
    STALE = 'stale'            # the record only, trajectory null: a newer plan is out
    DISCARDED = 'discarded'    # nothing: its timeline restarted, its stamp may be reused


def settle(frame: Frame, guarded: GuardedPlan, latency_ms: float, *, timeline: TimelineGuard,
           stats: NodeStats, tally: GuardTally, in_order: bool) -> Outcome:
    """The outcome of a frame's guarded plan, counted. in_order: one frame in flight, so a
    plan not newer than the last published one is stale (with frames in flight plans finish
    out of stamp order, and each is wanted)."""
    result = guarded.plan
    if not timeline.is_current(frame.epoch):
        stats.count('discarded_after_time_jump')
        return Outcome.DISCARDED
    if in_order and timeline.is_stale(frame.stamp):
        stats.count('stale')
        return Outcome.STALE
    if result.ok:
        timeline.published(frame.stamp)
    stats.planned(result, latency_ms)
    tally.add(guarded)
    return Outcome.PUBLISHED


def plan_problems(guarded: GuardedPlan) -> tuple[str | None, str | None]:
    """What the node logs of a published plan: a warning when the model's plan failed, an
    error when the guard published the stop plan (None: nothing to log)."""
    result = guarded.plan
    warning = None if result.ok else f'frame {result.stamp:.3f}: {result.failure}'
    error = None
    if guarded.stopped:
        why = guarded.fused.reason if guarded.fused else 'every chain was unsafe'
        error = f'frame {result.stamp:.3f}: stop plan published (plan guard): {why}'
    return warning, error
