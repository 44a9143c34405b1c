"""The model's prompt, from templates in config/prompts/ (never from code).

Templates use string.Template placeholders ($name): substitution only, no attribute access,
no evaluation. build_prompt fills them with the method's reasoning steps (the paper's four
CoT steps for cot and cot-sc, the motion step alone for zero-shot), the colour legend when
the image carries the visual prompt, and the ego history as text.
"""

from __future__ import annotations

import hashlib
import os
import string
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from offemma_msgs_py.config import config_path, load_yaml
from offemma_msgs_py.legend import Legend

from .history import EgoHistory
from .planner_config import VISUAL_PROMPTS as IMAGE_MODES

DEFAULT_TEMPLATES = 'prompts/offroad.yaml'
_HASH_HISTORY_MARK = '<ego history>'


@dataclass(frozen=True)
class Prompt:
    """One frame's prompt. hash identifies the templates and settings (not the per-frame
    history), so that recordings and replays can tell which prompt produced a reply."""

    system: str
    user: str
    hash: str


@dataclass(frozen=True)
class PromptTemplates:
    """The parsed template file (see config/prompts/offroad.yaml for the keys)."""

    system: str
    user: str
    image: Mapping[str, str]
    legend: str
    history: str
    history_incomplete: str
    history_empty: str
    history_line: str
    steps: Mapping[str, str]
    methods: Mapping[str, tuple[str, ...]]
    version: str = ''
    source: str = ''


def _text(data: Mapping[str, Any], key: str, where: str) -> str:
    value = data.get(key)
    if not isinstance(value, str):
        raise ValueError(f'{where}: prompt templates need a text `{key}`')
    return value


def templates_from_dict(data: Any, where: str = '<templates>') -> PromptTemplates:
    """Check and wrap a parsed template mapping; ValueError names what is wrong."""
    if not isinstance(data, Mapping):
        raise ValueError(f'{where}: prompt templates must be a mapping')
    image = data.get('image')
    step = data.get('step')
    methods = data.get('methods')
    if not isinstance(image, Mapping) or not all(isinstance(image.get(m), str)
                                                 for m in IMAGE_MODES):
        raise ValueError(f'{where}: `image` must give a text for each of {IMAGE_MODES}')
    if not isinstance(step, Mapping) or not all(isinstance(v, str) for v in step.values()):
        raise ValueError(f'{where}: `step` must map step names to texts')
    if not isinstance(methods, Mapping):
        raise ValueError(f'{where}: `methods` must map method names to lists of steps')
    method_steps: dict[str, tuple[str, ...]] = {}
    for method, names in methods.items():
        if not isinstance(names, list) or not names:
            raise ValueError(f'{where}: method {method!r} needs a non-empty list of steps')
        unknown = [n for n in names if n not in step]
        if unknown:
            raise ValueError(f'{where}: method {method!r} names unknown steps {unknown}')
        method_steps[str(method)] = tuple(str(n) for n in names)
    templates = PromptTemplates(
        system=_text(data, 'system', where), user=_text(data, 'user', where),
        image={m: str(image[m]) for m in IMAGE_MODES}, legend=_text(data, 'legend', where),
        history=_text(data, 'history', where),
        history_incomplete=_text(data, 'history_incomplete', where),
        history_empty=_text(data, 'history_empty', where),
        history_line=_text(data, 'history_line', where),
        steps={str(k): str(v) for k, v in step.items()}, methods=method_steps,
        version=str(data.get('version', '')), source=where)
    for name, text in _all_texts(templates):
        if not string.Template(text).is_valid():
            raise ValueError(f'{where}: template {name} has a malformed $ placeholder '
                             '(write $$ for a literal dollar)')
    return templates


def _all_texts(t: PromptTemplates) -> list[tuple[str, str]]:
    texts = [('system', t.system), ('user', t.user), ('legend', t.legend),
             ('history', t.history), ('history_incomplete', t.history_incomplete),
             ('history_empty', t.history_empty), ('history_line', t.history_line)]
    texts += [(f'image.{k}', v) for k, v in t.image.items()]
    texts += [(f'step.{k}', v) for k, v in t.steps.items()]
    return texts


def load_templates(path: str | os.PathLike[str] = DEFAULT_TEMPLATES) -> PromptTemplates:
    """Read a template file (a path, or a name in the config directory)."""
    return templates_from_dict(load_yaml(path), str(config_path(path)))


def _fill(template: str, name: str, values: Mapping[str, object]) -> str:
    try:
        return string.Template(template).substitute(values)
    except KeyError as exc:
        raise ValueError(f'prompt template {name} uses unknown placeholder ${exc.args[0]} '
                         f'(known: {", ".join(sorted(values))})') from exc
    except ValueError as exc:
        raise ValueError(f'prompt template {name}: {exc}') from exc


def history_text(history: EgoHistory, templates: PromptTemplates) -> str:
    """The ego history block: one line per sample (speed m/s, curvature 1/m)."""
    if history.empty:
        return templates.history_empty
    lines = [_fill(templates.history_line, 'history_line',
                   {'t': f'{t:g}', 'speed': f'{v:.2f}', 'curvature': f'{c:.3f}'})
             for t, v, c in zip(history.times, history.speeds, history.curvatures, strict=True)]
    text = _fill(templates.history, 'history', {'history': '\n'.join(lines)})
    if not history.complete:
        text += '\n' + templates.history_incomplete
    return text


def answer_format(n: int) -> str:
    """[(v1, c1), (v2, c2), ..., (vn, cn)] for n steps (written out when n <= 3)."""
    if n <= 3:
        return '[' + ', '.join(f'(v{i}, c{i})' for i in range(1, n + 1)) + ']'
    return f'[(v1, c1), (v2, c2), ..., (v{n}, c{n})]'


def build_prompt(method: str, history: EgoHistory, horizon_steps: int,  # noqa: PLR0917
                 dt_s: float, legend: Legend | None, templates: PromptTemplates, *,
                 image_mode: str | None = None) -> Prompt:
    """The system and user texts for one frame.

    legend: the colour legend to explain (None: the image carries no visual prompt).
    image_mode: what the image is (overlay | mask | raw | none); by default overlay when a
    legend is given, else raw.
    """
    if method not in templates.methods:
        raise ValueError(f'unknown method {method!r}; the templates know '
                         f'{", ".join(templates.methods)}')
    if horizon_steps < 1:
        raise ValueError(f'horizon_steps must be >= 1, got {horizon_steps}')
    if not dt_s > 0:
        raise ValueError(f'dt_s must be positive, got {dt_s}')
    mode = image_mode or ('overlay' if legend is not None else 'raw')
    if mode not in IMAGE_MODES:
        raise ValueError(f'unknown image mode {mode!r}; known: {", ".join(IMAGE_MODES)}')
    step_values = {'n': str(horizon_steps), 'dt': f'{dt_s:g}',
                   'horizon_s': f'{horizon_steps * dt_s:g}',
                   'answer_format': answer_format(horizon_steps)}
    names = templates.methods[method]
    numbered = len(names) > 1
    steps = []
    for i, name in enumerate(names, start=1):
        body = _fill(templates.steps[name], f'step.{name}', step_values)
        steps.append(f'Step {i}. {body}' if numbered else body)
    if legend is not None and mode in ('overlay', 'mask'):
        visual_legend = _fill(templates.legend, 'legend', {'legend': legend.prompt_text()})
        visual_legend += '\n\n'
    else:
        visual_legend = ''
    system = _fill(templates.system, 'system', step_values)

    def user_with(history_block: str) -> str:
        return _fill(templates.user, 'user', {
            **step_values, 'image': templates.image[mode], 'visual_legend': visual_legend,
            'history_text': history_block, 'steps': '\n\n'.join(steps)})

    user = user_with(history_text(history, templates))
    digest = hashlib.sha256('\x00'.join([system, user_with(_HASH_HISTORY_MARK)]).encode())
    return Prompt(system=system, user=user, hash=digest.hexdigest()[:12])
