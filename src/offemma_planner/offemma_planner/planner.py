"""One frame in, one plan out: prompt -> N sampled replies -> parse -> integrate -> fuse.

The planner is plain Python (no ROS): the node, the replay tool and the tests share it. It
never raises for what the model or the backend does: a frame whose chains all fail, or whose
backend fails, gets a PlanResult with trajectory None and a failure that says why, so that
every frame is counted (an unparseable frame is a failure, not a skipped frame).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offemma_msgs_py.legend import Legend, load_legend

from .backends.base import Backend, BackendError, GenerationRequest
from .cot_sc import fuse_cot_sc_result
from .history import EgoHistory
from .kinematics import integrate_actions
from .parsing import MAX_CHARS, ActionLimits, ParseFailure, parse_actions
from .planner_config import PlannerConfig
from .prompts import Prompt, PromptTemplates, build_prompt, load_templates

_log = logging.getLogger(__name__)

TIMING_KEYS = ('prompt', 'generate', 'parse', 'integrate', 'fuse', 'total')
#: A chain's text in the reasoning record is cut to its last this many characters (the
#: parser reads no more either); a RecordingBackend keeps the full replies.
RECORD_TEXT_CHARS = MAX_CHARS


@dataclass(frozen=True)
class ChainResult:
    """One sampled chain: its reply, what was parsed from it, and whether fusion kept it
    (kept: all its values were averaged; kept_fraction: the share of its step/axis values
    that were, which the sigma rule decides per value)."""

    index: int
    text: str
    actions: tuple[tuple[float, float], ...] | None
    trajectory: np.ndarray | None
    failure: str | None
    kept: bool = False
    kept_fraction: float = 0.0

    def to_record(self) -> dict[str, Any]:
        text = self.text
        if len(text) > RECORD_TEXT_CHARS:
            text = (f'[{len(text) - RECORD_TEXT_CHARS} characters cut] '
                    + text[-RECORD_TEXT_CHARS:])
        return {'index': self.index, 'text': text,
                'actions': [list(a) for a in self.actions] if self.actions is not None else None,
                'trajectory': _xy_list(self.trajectory), 'failure': self.failure,
                'kept': self.kept, 'kept_fraction': self.kept_fraction}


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
        if config.method not in self.templates.methods:
            raise ValueError(f'parameter method = {config.method!r} has no template in '
                             f'{config.prompts_file} (have: {", ".join(self.templates.methods)})')
        if config.uses_legend:
            self.legend: Legend | None = legend if legend is not None else load_legend(
                config.legend_file)
        else:
            self.legend = None
        self.limits = ActionLimits(min_speed=config.limits_min_speed_mps,
                                   max_speed=config.limits_max_speed_mps,
                                   max_abs_curvature=config.limits_max_abs_curvature)
        # Fill the templates once now, so that a broken template fails at start-up.
        build_prompt(config.method, EgoHistory((), (), (), False), config.horizon_steps,
                     config.horizon_dt_s, self.legend, self.templates,
                     image_mode=config.visual_prompt)

    @property
    def samples(self) -> int:
        return self.config.effective_samples

    def close(self) -> None:
        self.backend.close()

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
        prompt = build_prompt(cfg.method, history, n, dt, self.legend, self.templates,
                              image_mode=cfg.visual_prompt)
        timings['prompt'] = (time.perf_counter() - t0) * 1e3
        if not math.isfinite(stamp):
            return result(None, [], f'bad_input: stamp {stamp!r} is not finite', prompt)
        request = GenerationRequest(
            system_prompt=prompt.system, user_prompt=prompt.user,
            images=() if cfg.visual_prompt == 'none' else tuple(images),
            samples=self.samples, history=history, stamp=stamp, prompt_hash=prompt.hash,
            max_new_tokens=cfg.generation_max_new_tokens,
            temperature=cfg.generation_temperature, top_p=cfg.generation_top_p,
            seed=cfg.generation_seed,
            extra={'horizon_steps': n, 'dt_s': dt, 'method': cfg.method})

        t0 = time.perf_counter()
        try:
            replies = list(self.backend.generate(request))
        except BackendError as exc:
            timings['generate'] = (time.perf_counter() - t0) * 1e3
            return result(None, [], f'backend_error: {exc}', prompt)
        except Exception as exc:  # noqa: BLE001 - a backend bug must not stop the node
            _log.exception('backend %s raised an unexpected error', self.backend)
            timings['generate'] = (time.perf_counter() - t0) * 1e3
            return result(None, [], f'backend_error: unexpected {type(exc).__name__}: {exc}',
                          prompt)
        timings['generate'] = (time.perf_counter() - t0) * 1e3

        t0 = time.perf_counter()
        parsed: list[tuple[str, tuple[tuple[float, float], ...] | None, str | None]] = []
        for i in range(self.samples):
            if i >= len(replies):
                parsed.append(('', None, 'missing_reply: the backend returned '
                               f'{len(replies)} of {self.samples} replies'))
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
                              failure=failure, kept=kept[i], kept_fraction=kept_fraction[i])
                  for i, (text, actions, failure) in enumerate(parsed)]
        failure = None
        if fused is None:
            summary = ', '.join(f'{reason} x{count}'
                                for reason, count in sorted(_failure_counts(chains).items()))
            failure = f'no_valid_chain: {summary}'
        return result(fused, chains, failure, prompt)


__all__ = ['TIMING_KEYS', 'ChainResult', 'ParseFailure', 'PlanResult', 'Planner']
