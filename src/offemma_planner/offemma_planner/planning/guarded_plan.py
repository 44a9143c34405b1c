"""What the planner does with the plan guard's verdicts: guard.mode applied to a plan.

guard/plan_guard.py judges trajectories; this module takes a planned frame, its labels and
the guard's memory, asks the guard about every chain and the fused path in one batch, and
does what the mode says: nothing (report), leaves the unsafe chains out and fuses the rest
again (chains), puts the feasible stop in place of an unsafe fused path (stop), or the safe
plan nearest to it (steer). GuardTally keeps the counts that planner_node publishes on
/diagnostics. Plain Python, no ROS.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_planner.core.camera import CameraModel
from offemma_planner.core.cot_sc import fuse_cot_sc_result
from offemma_planner.core.vehicle import VehicleSpec
from offemma_planner.guard.plan_guard import (
    GroundMemory,
    GuardMode,
    GuardResult,
    LabelsError,
    PlanGuard,
    Verdict,
    camera_problem,
    check_labels,
)
from offemma_planner.guard.steer import actions_of, fan, feasible_stop, path_gap, speed_now_of
from offemma_planner.planning.planner import ChainResult, PlanResult
from offemma_planner.planning.planner_config import PlannerConfig


@dataclass(frozen=True)
class GuardedPlan:
    """A plan after the guard: what to publish, and the verdicts that decided it.

    action: 'none', 'chains_dropped' (some chains left out before fusion), 'steered' (a
    safe chain or fan alternative in place of the fused path, steered_from says which) or
    'stop' (the published path is the feasible stop; steered_from says why).
    published_result: the verdict on the replacement that was published. fused: the
    verdict on the model's fused path, the frame's verdict (None where there was no path);
    refused: with chains_dropped, the verdict on the path fused again from the safe chains,
    which is the one published.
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
    steered_from: str | None = None
    published_result: GuardResult | None = None
    camera_error: str | None = None
    speed_now_mps: float | None = None
    alternatives_checked: int = 0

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
    def outcome(self) -> str | None:
        """kept (the model's fused path went out), steered (another safe path did, as
        steered_from says) or stopped (the feasible stop); None with the guard off."""
        if self.mode is GuardMode.OFF:
            return None
        return {'stop': 'stopped', 'none': 'kept'}.get(self.action, 'steered')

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
                'elapsed_ms': round(self.elapsed_ms, 3),
                'outcome': self.outcome, 'steered_from': self.steered_from,
                'published': (self.published_result.to_record()
                              if self.published_result is not None else None),
                'camera_error': self.camera_error, 'speed_now_mps': self.speed_now_mps,
                'alternatives_checked': self.alternatives_checked}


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
        self.counts['frames_kept'] += guarded.outcome == 'kept'
        self.counts['frames_steered'] += guarded.outcome == 'steered'
        self.counts['camera_bad'] += guarded.camera_error is not None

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
        values['last_outcome'] = last.outcome or ''
        values['last_steered_from'] = last.steered_from or ''
        if last.stopped:
            why = fused.reason if fused is not None else 'every chain was unsafe'
            return ERROR, f'stop plan published: {why}'[:200], values
        if last.camera_error is not None:
            return WARN, f'camera refused for the guard: {last.camera_error}'[:200], values
        if last.action == 'steered':
            why = fused.reason if fused is not None else ''
            return WARN, f'steered to {last.steered_from}: {why}'[:200], values
        if last.labels_state != 'ok':
            what = last.labels_error or 'no labels of its stamp arrived in time'
            return WARN, f'last frame unseen: labels {last.labels_state}: {what}'[:200], values
        return OK, f'last frame {values["last_verdict"]}', values


#: The counters GuardTally publishes, in order.
TALLY_KEYS = ('frames_guarded', 'frames_ok', 'frames_unsafe', 'frames_unseen', 'frames_stopped',
              'chains_dropped', 'labels_ok', 'labels_missing', 'labels_bad', 'frames_kept',
              'frames_steered', 'camera_bad')


def stop_plan(plan: PlanResult, steps: int) -> PlanResult:
    """plan with its path replaced by standing still at once: every point at the origin.
    The guard publishes feasible_stop instead; this is the halt for a vehicle already at
    rest."""
    return replace(plan, trajectory=np.zeros((steps, 2)), failure=None)


def guard_plan(plan: PlanResult, guard: PlanGuard, mode: GuardMode | str, *,
               labels: np.ndarray | None, camera: CameraModel | None,
               config: PlannerConfig, labels_error: str | None = None,
               memory: GroundMemory | None = None, vehicle: VehicleSpec | None = None,
               speed_now_mps: float | None = None,
               curvature_now_per_m: float | None = None) -> GuardedPlan:
    """Apply the guard to a planned frame as `mode` says; never raises.

    chains: the unsafe chains are left out and the rest fused again by the planner's rule,
    so the consensus is taken among safe answers; the re-fused path is checked again, and
    none left or an unsafe re-fused path gives the feasible stop. stop: an unsafe fused path
    becomes the feasible stop. steer: an unsafe fused path becomes the safe chain nearest to
    it, else the best of the fan of feasible alternatives, else the feasible stop. A frame
    that had no plan stays without one. labels_error: why the frame's labels message could
    not be read (the labels are then None). memory: the ground remembered and the obstacles
    tracked (TraversabilityMemory.view() at this frame's stamp). speed_now_mps and
    curvature_now_per_m: the vehicle's speed and the curvature it drives (from odometry),
    which the feasible stop starts from; None: the fused path's first step.
    """
    mode = GuardMode(mode)
    if mode is GuardMode.OFF:
        return GuardedPlan(plan, mode)
    start = time.perf_counter()
    vehicle = vehicle or VehicleSpec()
    labels_state = 'bad' if labels_error else 'missing' if labels is None else 'ok'
    if labels is not None:
        try:
            labels = check_labels(labels, camera)
        except LabelsError as exc:
            labels_error, labels, labels_state = str(exc), None, 'bad'
    if labels is not None and camera is None:
        camera = guard.camera_for(labels)
    camera_error = camera_problem(camera) if camera is not None else None
    dt = plan.dt_s

    def check(trajectories: list[np.ndarray | None]) -> list[GuardResult | None]:
        """The verdicts, all in one batch; None where a chain has no trajectory."""
        present = [t for t in trajectories if t is not None]
        if labels_error is not None and memory is None:
            found = [GuardResult.unseen(f'bad labels image: {labels_error}')] * len(present)
        else:
            found = guard.check_many(labels, camera, present, dt, memory)
        answers = iter(found)
        return [None if t is None else next(answers) for t in trajectories]

    *chain_results, fused = check([c.trajectory for c in plan.chains] + [plan.trajectory])
    chains = tuple(chain_results)
    speed = speed_now_mps if speed_now_mps is not None and math.isfinite(speed_now_mps) \
        else speed_now_of(plan.trajectory, dt)
    first = actions_of(plan.trajectory, dt)[:1] if plan.trajectory is not None else []
    curvature = curvature_now_per_m if curvature_now_per_m is not None \
        and math.isfinite(curvature_now_per_m) else first[0][1] if first else 0.0
    decision = _Decision(plan)

    def stop(base: PlanResult, why: str) -> None:
        alternative = feasible_stop(speed, curvature, config.horizon_steps, dt, vehicle)
        decision.action, decision.steered_from = 'stop', why
        decision.published = replace(base, trajectory=alternative.trajectory, failure=None)
        decision.result = check([alternative.trajectory])[0]

    if plan.trajectory is not None and mode is GuardMode.CHAINS:
        decision.dropped = tuple(c.index for c, r in zip(plan.chains, chains, strict=True)
                                 if r is not None and r.verdict is Verdict.UNSAFE)
        if decision.dropped:
            refused_plan = _refuse(plan, decision.dropped, config)
            if refused_plan.trajectory is None:
                stop(refused_plan, 'every chain unsafe')
            else:
                decision.refused = check([refused_plan.trajectory])[0]
                if decision.refused is not None and decision.refused.verdict is Verdict.UNSAFE:
                    stop(refused_plan, 'the path fused again from the safe chains is unsafe')
                else:
                    decision.action, decision.published = 'chains_dropped', refused_plan
    elif plan.trajectory is not None and fused is not None and \
            fused.verdict is Verdict.UNSAFE and mode in (GuardMode.STOP, GuardMode.STEER) and \
            (mode is GuardMode.STOP or not _steer(decision, plan, chains, check,
                                                  speed=speed, vehicle=vehicle, guard=guard)):
        stop(plan, 'fused path unsafe')
    published = decision.published
    elapsed = (time.perf_counter() - start) * 1e3
    published = replace(published, timings_ms={**published.timings_ms, 'guard': elapsed})
    return GuardedPlan(published, mode, chains, fused, decision.action, decision.dropped,
                       labels_error, elapsed, labels_state, decision.refused,
                       steered_from=decision.steered_from, published_result=decision.result,
                       camera_error=camera_error, speed_now_mps=round(speed, 3),
                       alternatives_checked=decision.alternatives)


@dataclass
class _Decision:
    """What guard_plan settles on, filled in as it goes."""

    published: PlanResult
    action: str = 'none'
    dropped: tuple[int, ...] = ()
    refused: GuardResult | None = None
    steered_from: str | None = None
    result: GuardResult | None = None
    alternatives: int = 0


def _steer(decision: _Decision, plan: PlanResult, chains: Sequence[GuardResult | None],
           check: Callable[[list[np.ndarray | None]], list[GuardResult | None]], *,
           speed: float, vehicle: VehicleSpec, guard: PlanGuard) -> bool:
    """Put the safe plan nearest to the unsafe fused path into decision: a chain that is
    not unsafe (ok before unseen: it is the model's own answer), else the nearest fan plan
    judged ok (the guard's own invention must be seen safe); False when there is none."""
    fused = plan.trajectory
    assert fused is not None

    def rank(result: GuardResult, trajectory: np.ndarray, *, seen: bool = False
             ) -> tuple[bool, float] | None:
        if result.verdict is Verdict.UNSAFE or (seen and result.verdict is not Verdict.OK):
            return None
        return (result.verdict is not Verdict.OK, path_gap(trajectory, fused))

    options = [(r, c.trajectory, f'chain {c.index} ({res.verdict.value})', res)
               for c, res in zip(plan.chains, chains, strict=True)
               if c.trajectory is not None and res is not None
               and (r := rank(res, c.trajectory)) is not None]
    if not options:
        alternatives = fan(fused, plan.dt_s, speed, vehicle, guard.config.steer)
        decision.alternatives = len(alternatives)
        checked = check([a.trajectory for a in alternatives])
        options = [(r, a.trajectory, a.source, res)
                   for a, res in zip(alternatives, checked, strict=True)
                   if res is not None and (r := rank(res, a.trajectory, seen=True)) is not None]
    if not options:
        return False
    _, trajectory, source, result = min(options, key=lambda option: option[0])
    decision.action, decision.steered_from, decision.result = 'steered', source, result
    decision.published = replace(plan, trajectory=trajectory, failure=None)
    return True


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
