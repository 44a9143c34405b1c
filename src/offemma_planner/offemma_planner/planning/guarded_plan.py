"""What the planner does with the plan guard's verdicts: guard.mode applied to a plan.

guard.py judges trajectories; this module takes a planned frame and its labels, asks the
guard about every chain and the fused path in one batch, and does what the mode says:
nothing (report), leaves the unsafe chains out and fuses the rest again (chains), or puts
the stop plan in place of an unsafe fused path (stop). GuardTally keeps the counts that
planner_node publishes on /diagnostics. Plain Python, no ROS.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_planner.core.camera import CameraModel
from offemma_planner.core.cot_sc import fuse_cot_sc_result
from offemma_planner.guard.plan_guard import (
    GuardMode,
    GuardResult,
    LabelsError,
    PlanGuard,
    Verdict,
    check_labels,
)
from offemma_planner.planning.planner import ChainResult, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig


@dataclass(frozen=True)
class GuardedPlan:
    """A plan after the guard: what to publish, and the verdicts that decided it.

    action: 'none', 'chains_dropped' (some chains left out before fusion) or 'stop' (the
    published path is the stop plan). fused: the verdict on the model's fused path, the
    frame's verdict (None where there was no path); refused: with chains_dropped, the
    verdict on the path fused again from the safe chains, which is the one published.
    """

    plan: PlanResult
    mode: GuardMode
    chains: tuple[GuardResult | None, ...] = ()
    fused: GuardResult | None = None
    action: str = 'none'
    dropped: tuple[int, ...] = ()
    labels_error: str | None = None
    elapsed_ms: float = 0.0
    labels_state: str = 'ok'       # ok | missing | bad
    refused: GuardResult | None = None

    @property
    def verdict(self) -> Verdict | None:
        """The frame's verdict (on the fused path); None with the guard off."""
        if self.mode is GuardMode.OFF:
            return None
        return self.fused.verdict if self.fused is not None else Verdict.UNSEEN

    @property
    def stopped(self) -> bool:
        return self.action == 'stop'

    @property
    def unsafe_chains(self) -> frozenset[int]:
        """The indices of the chains the guard found unsafe (none with the guard off)."""
        if not self.chains:
            return frozenset()
        return frozenset(chain.index for chain, result
                         in zip(self.plan.chains, self.chains, strict=True)
                         if result is not None and result.verdict is Verdict.UNSAFE)

    def to_record(self) -> dict[str, Any]:
        """The `guard` field of the reasoning record."""
        return {'mode': self.mode.value,
                'verdict': self.verdict.value if self.verdict is not None else None,
                'action': self.action, 'dropped_chains': list(self.dropped),
                'labels': self.labels_state, 'labels_error': self.labels_error,
                'fused': self.fused.to_record() if self.fused is not None else None,
                'refused': self.refused.to_record() if self.refused is not None else None,
                'chains': [c.to_record() if c is not None else None for c in self.chains],
                'elapsed_ms': round(self.elapsed_ms, 3)}


@dataclass
class GuardTally:
    """The guard's counts and last frame, for /diagnostics. Not thread-safe by itself: the
    node updates and reads it under its lock."""

    counts: Counter[str] = field(default_factory=Counter)
    last: GuardedPlan | None = None

    def add(self, guarded: GuardedPlan) -> None:
        if guarded.mode is GuardMode.OFF:
            return
        self.last = guarded
        self.counts['frames_guarded'] += 1
        self.counts[f'frames_{guarded.verdict.value if guarded.verdict else "unseen"}'] += 1
        self.counts['frames_stopped'] += guarded.stopped
        self.counts['chains_dropped'] += len(guarded.dropped)
        self.counts[f'labels_{guarded.labels_state}'] += 1

    def status(self) -> tuple[int, str, dict[str, Any]]:
        """(level, message, values): ERROR when the last frame got the stop plan, WARN when
        its labels were missing or broken, else OK."""
        values: dict[str, Any] = {key: self.counts.get(key, 0) for key in TALLY_KEYS}
        last = self.last
        if last is None:
            return OK, 'no frame guarded yet', values
        fused = last.fused
        values['last_verdict'] = last.verdict.value if last.verdict else ''
        values['last_reason'] = fused.reason if fused is not None else ''
        values['last_labels_error'] = last.labels_error or ''
        if last.stopped:
            why = fused.reason if fused is not None else 'every chain was unsafe'
            return ERROR, f'stop plan published: {why}'[:200], values
        if last.labels_state != 'ok':
            what = last.labels_error or 'no labels of its stamp arrived in time'
            return WARN, f'last frame unseen: labels {last.labels_state}: {what}'[:200], values
        return OK, f'last frame {values["last_verdict"]}', values


#: The counters GuardTally publishes, in order.
TALLY_KEYS = ('frames_guarded', 'frames_ok', 'frames_unsafe', 'frames_unseen', 'frames_stopped',
              'chains_dropped', 'labels_ok', 'labels_missing', 'labels_bad')


def stop_plan(plan: PlanResult, steps: int) -> PlanResult:
    """plan with its path replaced by standing still: every point at the origin (zero
    speed), so that a controller that follows the path stops."""
    return replace(plan, trajectory=np.zeros((steps, 2)), failure=None)


def guard_plan(plan: PlanResult, guard: PlanGuard, mode: GuardMode | str, *,
               labels: np.ndarray | None, camera: CameraModel | None,
               config: PlannerConfig, labels_error: str | None = None) -> GuardedPlan:
    """Apply the guard to a planned frame as `mode` says; never raises.

    chains: the unsafe chains are left out and the rest fused again by the planner's rule,
    so the consensus is taken among safe answers; none left: the stop plan. stop: an unsafe
    fused path becomes the stop plan. A frame that had no plan stays without one.
    labels_error: why the frame's labels message could not be read (the labels are then
    None and every verdict unseen).
    """
    mode = GuardMode(mode)
    if mode is GuardMode.OFF:
        return GuardedPlan(plan, mode)
    start = time.perf_counter()
    labels_state = 'bad' if labels_error else 'missing' if labels is None else 'ok'
    if labels is not None:
        try:
            labels = check_labels(labels, camera)
        except LabelsError as exc:
            labels_error, labels, labels_state = str(exc), None, 'bad'
    if labels is not None and camera is None:
        camera = guard.camera_for(labels)
    dt = plan.dt_s

    def check(trajectories: list[np.ndarray | None]) -> list[GuardResult | None]:
        """The verdicts, all in one batch; None where a chain has no trajectory."""
        present = [t for t in trajectories if t is not None]
        if labels_error is not None:
            found = [GuardResult.unseen(f'bad labels image: {labels_error}')] * len(present)
        else:
            found = guard.check_many(labels, camera, present, dt)
        answers = iter(found)
        return [None if t is None else next(answers) for t in trajectories]

    *chain_results, fused = check([c.trajectory for c in plan.chains] + [plan.trajectory])
    chains = tuple(chain_results)
    action = 'none'
    dropped: tuple[int, ...] = ()
    refused: GuardResult | None = None
    published = plan
    if plan.trajectory is not None and mode is GuardMode.CHAINS:
        dropped = tuple(c.index for c, r in zip(plan.chains, chains, strict=True)
                        if r is not None and r.verdict is Verdict.UNSAFE)
        if dropped:
            published = _refuse(plan, dropped, config)
            if published.trajectory is None:
                action, published = 'stop', stop_plan(published, config.horizon_steps)
            else:
                action, refused = 'chains_dropped', check([published.trajectory])[0]
    elif mode is GuardMode.STOP and fused is not None and fused.verdict is Verdict.UNSAFE:
        action, published = 'stop', stop_plan(plan, config.horizon_steps)
    elapsed = (time.perf_counter() - start) * 1e3
    published = replace(published, timings_ms={**published.timings_ms, 'guard': elapsed})
    return GuardedPlan(published, mode, chains, fused, action, dropped, labels_error, elapsed,
                       labels_state, refused)


def _refuse(plan: PlanResult, dropped: Sequence[int], config: PlannerConfig) -> PlanResult:
    """plan fused again without the dropped chains (trajectory None when none is left)."""
    safe = [c for c in plan.chains if c.trajectory is not None and c.index not in dropped]
    marks: dict[int, tuple[bool, float]] = {c.index: (False, 0.0) for c in plan.chains}
    fused: np.ndarray | None = None
    if len(safe) > 1 and config.method == 'cot-sc':
        fusion = fuse_cot_sc_result([c.trajectory for c in safe],  # type: ignore[misc]
                                    config.fusion_rule, config.fusion_eps, config.fusion_mad_k)
        fused = fusion.trajectory
        for chain, kept, fraction in zip(safe, fusion.chain_kept, fusion.kept_fraction,
                                         strict=True):
            marks[chain.index] = (kept, fraction)
    elif safe:
        fused = safe[0].trajectory
        marks[safe[0].index] = (True, 1.0)
    chains: list[ChainResult] = [replace(c, kept=marks[c.index][0],
                                         kept_fraction=marks[c.index][1]) for c in plan.chains]
    return replace(plan, trajectory=fused, chains=chains)


__all__ = ['TALLY_KEYS', 'GuardTally', 'GuardedPlan', 'guard_plan', 'stop_plan']
