"""One frame in, one plan out: prompts -> N sampled chains -> parse -> integrate -> fuse.

A chain is the method's calls in order (one call for zero-shot, cot and cot-sc; four for
openemma, three for lightemma), each call's prompt holding the earlier answers it uses; the
reply of the method's actions call is parsed. The planner is plain Python (no ROS): the
node, the replay tool and the tests share it. It never raises for what the model or the
backend does: a frame whose chains all fail, or whose backend fails in any call, gets a
PlanResult with trajectory None and a failure that says why (and which call), so that every
frame is counted (an unparseable frame is a failure, not a skipped frame).

Cross-frame state (openemma's previous intent) is kept per Planner, that is per run: it is
dropped by reset(), when a frame's stamp is before the previous frame's (time jumped back),
and when it is older than the method's max_age_s.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offemma_msgs_py.legend import Legend, load_legend
from offemma_planner.backends.base import Backend, BackendError, GenerationRequest
from offemma_planner.core.cot_sc import fuse_cot_sc_result
from offemma_planner.core.history import EgoHistory
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.core.parsing import MAX_CHARS, ActionLimits, ParseFailure, parse_actions
from offemma_planner.planning.planner_config import PlannerConfig
from offemma_planner.planning.prompts import Prompt, PromptBuilder, PromptTemplates, load_templates

_log = logging.getLogger(__name__)

TIMING_KEYS = ('prompt', 'generate', 'parse', 'integrate', 'fuse', 'total')
#: A chain's text in the reasoning record is cut to its last this many characters (the
#: parser reads no more either); a RecordingBackend keeps the full replies.
RECORD_TEXT_CHARS = MAX_CHARS
#: At most this many chains ask a later call of a chained method at once.
MAX_CONCURRENT_CHAINS = 8

_Parsed = tuple[str, tuple[tuple[float, float], ...] | None, str | None]


def _cut(text: str) -> str:
    if len(text) <= RECORD_TEXT_CHARS:
        return text
    return f'[{len(text) - RECORD_TEXT_CHARS} characters cut] ' + text[-RECORD_TEXT_CHARS:]


class _CallError(Exception):
    """A backend failure in one call of a chain; message names the call."""


@dataclass(frozen=True)
class ChainResult:
    """One sampled chain: its reply, what was parsed from it, and whether fusion kept it
    (kept: all its values were averaged; kept_fraction: the share of its step/axis values
    that were, which the sigma rule decides per value). text is the reply that was parsed;
    calls, for a chained method, holds every call's (name, reply) in order."""

    index: int
    text: str
    actions: tuple[tuple[float, float], ...] | None
    trajectory: np.ndarray | None
    failure: str | None
    kept: bool = False
    kept_fraction: float = 0.0
    calls: tuple[tuple[str, str], ...] = ()

    def to_record(self) -> dict[str, Any]:
        record = {'index': self.index, 'text': _cut(self.text),
                  'actions': [list(a) for a in self.actions] if self.actions is not None
                  else None,
                  'trajectory': _xy_list(self.trajectory), 'failure': self.failure,
                  'kept': self.kept, 'kept_fraction': self.kept_fraction}
        if self.calls:
            record['calls'] = [{'name': name, 'text': _cut(text)} for name, text in self.calls]
        return record


@dataclass(frozen=True)
class PlanResult:
    """The plan of one frame. trajectory is (n, 2) x, y in the base frame at the stamp,
    one point per horizon step, or None with failure set."""

    stamp: float
    trajectory: np.ndarray | None
    chains: list[ChainResult]
    failure: str | None
    timings_ms: dict[str, float]
    backend: str
    model: str
    method: str
    samples: int
    prompt_hash: str
    fusion_rule: str | None = None
    dt_s: float = 1.0
    prompt: Prompt | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return self.trajectory is not None

    @property
    def chain_failures(self) -> Counter[str]:
        """How many chains failed for each reason (parse failure value or backend note)."""
        return _failure_counts(self.chains)

    def to_record(self, frame_id: str) -> dict[str, Any]:
        """The reasoning record (offemma_msgs_py.reasoning.encode_reasoning's fields)."""
        return {
            'stamp': self.stamp, 'frame_id': frame_id, 'backend': self.backend,
            'model': self.model, 'method': self.method, 'samples': self.samples,
            'trajectory': _xy_list(self.trajectory),
            'chains': [c.to_record() for c in self.chains], 'failure': self.failure,
            'timings_ms': dict(self.timings_ms), 'prompt_hash': self.prompt_hash,
            'fusion_rule': self.fusion_rule, 'dt_s': self.dt_s,
        }


def _failure_counts(chains: Sequence[ChainResult]) -> Counter[str]:
    return Counter(str(c.failure).split(':', 1)[0] for c in chains if c.failure)


def _xy_list(xy: np.ndarray | None) -> list[list[float]] | None:
    return None if xy is None else [[float(x), float(y)] for x, y in np.asarray(xy)]


class Planner:
    """Plans frames with one backend under one PlannerConfig.

    templates and legend default to the files the config names (legend only when the
    visual prompt carries the label colours).
    """

    def __init__(self, config: PlannerConfig, backend: Backend, *,
                 templates: PromptTemplates | None = None,
                 legend: Legend | None = None) -> None:
        self.config = config
        self.backend = backend
        self.templates = templates if templates is not None else load_templates(
            config.prompts_file)
        if config.method not in self.templates.chains:
            raise ValueError(f'parameter method = {config.method!r} has no template in '
                             f'{config.prompts_file} (have: {", ".join(self.templates.chains)})')
        if config.uses_legend:
            self.legend: Legend | None = legend if legend is not None else load_legend(
                config.legend_file)
        else:
            self.legend = None
        self.limits = ActionLimits(min_speed=config.limits_min_speed_mps,
                                   max_speed=config.limits_max_speed_mps,
                                   max_abs_curvature=config.limits_max_abs_curvature)
        # Fills every call's template once, so that a broken template fails at start-up.
        self.prompts = PromptBuilder(config.method, config.horizon_steps, config.horizon_dt_s,
                                     self.legend, self.templates,
                                     image_mode=config.visual_prompt)
        self.method = self.prompts.spec
        self._state_lock = threading.Lock()
        self._remembered: tuple[float, str] | None = None  # (stamp, answer) of the last frame
        self._last_stamp: float | None = None  # the stamp of the frame begun last
        self._epoch = 0  # counts resets, so that a frame begun before one keeps nothing

    @property
    def samples(self) -> int:
        return self.config.effective_samples

    def close(self) -> None:
        self.backend.close()

    def reset(self) -> None:
        """Forget what was carried from earlier frames (a new run, or time jumped back)."""
        with self._state_lock:
            self._remembered = None
            self._last_stamp = None
            self._epoch += 1

    def _previous(self, stamp: float) -> tuple[str, int]:
        """$previous for this frame: the remembered answer if it is from an earlier frame of
        this run and at most max_age_s old, else the method's `none` text; and the epoch the
        frame began in. Frames planned side by side get the newest answer finished."""
        remember = self.method.remember
        with self._state_lock:
            if self._last_stamp is not None and stamp < self._last_stamp:
                self._remembered = None  # time went back: another run, or a seek
                self._epoch += 1
            self._last_stamp = stamp
            kept, epoch = self._remembered, self._epoch
        if remember is None:
            return '', epoch
        if kept is None or not 0 < stamp - kept[0] <= remember.max_age_s:
            return self.prompts.previous_text(None, 0.0), epoch
        return self.prompts.previous_text(kept[1], stamp - kept[0]), epoch

    def _remember(self, stamp: float, epoch: int, chains: Sequence[ChainResult]) -> None:
        """Keep this frame's answer of the remembered call (a kept chain's, else the first)
        unless time was reset since the frame began or a later frame's answer is kept."""
        remember = self.method.remember
        if remember is None:
            return
        answers = [(c.kept, dict(c.calls).get(remember.call)) for c in chains]
        ordered = [a for kept, a in answers if kept] + [a for _, a in answers]
        answer = next((a for a in ordered if a is not None), None)
        with self._state_lock:
            if epoch != self._epoch or (self._remembered is not None
                                        and self._remembered[0] > stamp):
                return
            self._remembered = None if answer is None else (stamp, answer)

    def _result(self, stamp: float, trajectory: np.ndarray | None, chains: list[ChainResult],
                failure: str | None, *, timings_ms: dict[str, float],
                prompt: Prompt | None) -> PlanResult:
        """A PlanResult carrying this planner's backend, model and method settings."""
        cfg = self.config
        return PlanResult(
            stamp=stamp, trajectory=trajectory, chains=chains, failure=failure,
            timings_ms=timings_ms, backend=str(getattr(self.backend, 'name', '?')),
            model=str(getattr(self.backend, 'model', '?')), method=cfg.method,
            samples=self.samples, prompt_hash=prompt.hash if prompt else '',
            fusion_rule=cfg.fusion_rule if cfg.method == 'cot-sc' else None,
            dt_s=cfg.horizon_dt_s, prompt=prompt)

    def not_planned(self, stamp: float, failure: str) -> PlanResult:
        """The result of a frame that never reached plan() (skipped, or a bad image), so
        that its reasoning record has the layout of every other one."""
        return self._result(stamp, None, [], failure, timings_ms={}, prompt=None)

    def plan(self, images: Sequence[np.ndarray], history: EgoHistory,
             stamp: float) -> PlanResult:
        """Plan one frame; failures are reported in the result, never raised."""
        cfg = self.config
        n, dt = cfg.horizon_steps, cfg.horizon_dt_s
        timings = dict.fromkeys(TIMING_KEYS, 0.0)
        start = time.perf_counter()

        def result(trajectory: np.ndarray | None, chains: list[ChainResult],
                   failure: str | None, prompt: Prompt | None) -> PlanResult:
            timings['total'] = (time.perf_counter() - start) * 1e3
            return self._result(stamp, trajectory, chains, failure, timings_ms=timings,
                                prompt=prompt)

        t0 = time.perf_counter()
        finite = math.isfinite(stamp)
        previous, epoch = (self._previous(stamp) if finite
                           else (self.prompts.previous_text(None, 0.0), -1))
        history_block = self.prompts.history_block(history)
        first_user = self.prompts.user(0, history_block, {}, previous)
        prompt = Prompt(system=self.prompts.system, user=first_user, hash=self.prompts.hash)
        timings['prompt'] = (time.perf_counter() - t0) * 1e3
        if not finite:
            return result(None, [], f'bad_input: stamp {stamp!r} is not finite', prompt)
        base = GenerationRequest(
            system_prompt=prompt.system, user_prompt=prompt.user,
            images=() if cfg.visual_prompt == 'none' else tuple(images),
            samples=self.samples, history=history, stamp=stamp, prompt_hash=prompt.hash,
            max_new_tokens=cfg.generation_max_new_tokens,
            temperature=cfg.generation_temperature, top_p=cfg.generation_top_p,
            seed=cfg.generation_seed,
            extra={'horizon_steps': n, 'dt_s': dt, 'method': cfg.method, 'limits': self.limits})

        t0 = time.perf_counter()
        try:
            replies, calls, missing = self._run_chains(base, history_block, previous, timings)
        except _CallError as exc:
            timings['generate'] = (time.perf_counter() - t0) * 1e3
            self._remember(stamp, epoch, [])
            return result(None, [], f'backend_error: {exc}', prompt)
        timings['generate'] = (time.perf_counter() - t0) * 1e3

        t0 = time.perf_counter()
        parsed: list[_Parsed] = []
        for i in range(self.samples):
            if missing[i] is not None:
                parsed.append(('', None, missing[i]))
                continue
            reply = replies[i]
            outcome = parse_actions(reply, n, self.limits)
            text = reply if isinstance(reply, str) else repr(reply)
            failure = None if outcome.ok else f'{outcome.failure}: {outcome.detail}'
            parsed.append((text, outcome.actions, failure))
        timings['parse'] = (time.perf_counter() - t0) * 1e3

        t0 = time.perf_counter()
        trajectories: list[np.ndarray | None] = []
        for i, (text, actions, _failure) in enumerate(parsed):
            with np.errstate(over='ignore', invalid='ignore'):  # checked just below
                xy = integrate_actions(actions, dt) if actions is not None else None
            if xy is not None and not np.all(np.isfinite(xy)):
                parsed[i] = (text, actions, 'non_finite: the trajectory overflows')
                xy = None
            trajectories.append(xy)
        timings['integrate'] = (time.perf_counter() - t0) * 1e3

        t0 = time.perf_counter()
        valid = [i for i, t in enumerate(trajectories) if t is not None]
        kept = [False] * len(parsed)
        kept_fraction = [0.0] * len(parsed)
        fused: np.ndarray | None = None
        if valid:
            if cfg.method == 'cot-sc' and len(valid) > 1:
                fusion = fuse_cot_sc_result([trajectories[i] for i in valid],  # type: ignore[misc]
                                            cfg.fusion_rule, cfg.fusion_eps, cfg.fusion_mad_k)
                fused = fusion.trajectory
                for i, chain_kept, fraction in zip(valid, fusion.chain_kept,
                                                   fusion.kept_fraction, strict=True):
                    kept[i], kept_fraction[i] = chain_kept, fraction
            else:
                fused = trajectories[valid[0]]
                kept[valid[0]], kept_fraction[valid[0]] = True, 1.0
        timings['fuse'] = (time.perf_counter() - t0) * 1e3

        chains = [ChainResult(index=i, text=text, actions=actions, trajectory=trajectories[i],
                              failure=failure, kept=kept[i], kept_fraction=kept_fraction[i],
                              calls=tuple(calls[i]) if self.method.chained else ())
                  for i, (text, actions, failure) in enumerate(parsed)]
        self._remember(stamp, epoch, chains)
        failure = None
        if fused is None:
            summary = ', '.join(f'{reason} x{count}'
                                for reason, count in sorted(_failure_counts(chains).items()))
            failure = f'no_valid_chain: {summary}'
        return result(fused, chains, failure, prompt)

    def _run_chains(self, base: GenerationRequest, history_block: str, previous: str,
                    timings: dict[str, float]
                    ) -> tuple[list[Any], list[list[tuple[str, str]]], list[str | None]]:
        """Ask every call of the method for all N chains, in order.

        A call whose prompt is the same for every chain (the first, or one that uses no
        earlier answer) is one request for N samples; any other is one request per chain, in
        flight together. Returns each chain's actions reply, its (call, reply) pairs, and why
        a chain has no reply (a backend that returned too few), or raises _CallError.
        """
        spec, total = self.method, self.samples
        calls: list[list[tuple[str, str]]] = [[] for _ in range(total)]
        missing: list[str | None] = [None] * total
        replies: list[Any] = [''] * total  # as the backend gave them: the parser checks them
        for k, call in enumerate(spec.calls):
            t0 = time.perf_counter()
            alive = [i for i in range(total) if missing[i] is None]
            if not alive:
                break
            # the first call uses no earlier answer: its text is the one plan() built
            users = {i: base.user_prompt if k == 0 else
                     self.prompts.user(k, history_block, dict(calls[i]), previous)
                     for i in alive}
            timings['prompt'] += (time.perf_counter() - t0) * 1e3
            t0 = time.perf_counter()
            request = dataclasses.replace(base, user_prompt=users[alive[0]],
                                          images=base.images if call.image else (),
                                          call=call.name if spec.chained else '')
            where = (f'call {k + 1} ({call.name}) of {spec.name}: ' if spec.chained else '')
            if len(set(users.values())) <= 1 and alive == list(range(total)):
                answers: dict[int, Any] = dict(enumerate(self._ask(request, where)))
            else:
                answers = self._ask_each(request, users, where)
            if spec.chained:
                timings[f'generate.{call.name}'] = (time.perf_counter() - t0) * 1e3
            for i in alive:
                if i in answers:
                    reply = answers[i]
                    calls[i].append((call.name, reply if isinstance(reply, str) else
                                     repr(reply)))
                    if k == spec.actions_index:
                        replies[i] = reply
                else:
                    got = sum(1 for j in alive if j in answers)
                    missing[i] = (f'missing_reply: {where}the backend returned {got} of '
                                  f'{len(alive)} replies')
        return replies, calls, missing

    def _ask(self, request: GenerationRequest, where: str) -> list[str]:
        """The backend's replies to one request; _CallError names the call on failure."""
        try:
            return list(self.backend.generate(request))
        except BackendError as exc:
            raise _CallError(f'{where}{exc}') from exc
        except Exception as exc:  # a backend bug must not stop the node: the frame fails
            _log.exception('backend %s raised an unexpected error', self.backend)
            raise _CallError(f'{where}unexpected {type(exc).__name__}: {exc}') from exc

    def _ask_each(self, request: GenerationRequest, users: dict[int, str], where: str
                  ) -> dict[int, Any]:
        """One single-sample request per chain (its own prompt and seed), all at once."""
        def one(i: int) -> list[str]:
            return self._ask(dataclasses.replace(request, user_prompt=users[i], samples=1,
                                                 first_chain=i, seed=request.seed + i), where)

        order = sorted(users)
        if len(order) == 1:
            results = [one(order[0])]
        else:
            workers = min(len(order), MAX_CONCURRENT_CHAINS)
            with ThreadPoolExecutor(max_workers=workers, thread_name_prefix='chain') as pool:
                futures = [pool.submit(one, i) for i in order]
                results = [f.result() for f in futures]  # the first failure is raised
        return {i: texts[0] for i, texts in zip(order, results, strict=True) if texts}


__all__ = ['TIMING_KEYS', 'ChainResult', 'ParseFailure', 'PlanResult', 'Planner']
