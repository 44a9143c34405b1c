"""The model's prompts, from templates in config/prompts/ (never from code).

Templates use string.Template placeholders ($name): substitution only, no attribute access,
no evaluation. A method is a chain of calls (a CallSpec each: its text, whether the image goes
with it, which earlier answers it is given, which call gives the actions). zero-shot, cot and
cot-sc are the one-call case: their call is the `user` template filled with the method's
reasoning steps (the paper's four CoT steps for cot and cot-sc, the motion step alone for
zero-shot). openemma and lightemma ask in several calls, each seeing earlier answers.
PromptBuilder fills them with the colour legend when the image carries the visual prompt,
the ego history as text, and the answers of earlier calls.
"""

from __future__ import annotations

import hashlib
import math
import os
import string
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from offemma_msgs_py.config import config_path, load_yaml
from offemma_msgs_py.legend import Legend
from offemma_planner.core.history import EgoHistory
from offemma_planner.planning.planner_config import VISUAL_PROMPTS as IMAGE_MODES

DEFAULT_TEMPLATES = 'prompts/offroad.yaml'
_HASH_HISTORY_MARK = '<ego history>'
#: The name of the one call of a single-call method (zero-shot, cot, cot-sc).
SINGLE_CALL = 'plan'
#: Placeholders every call text may use; a call's name must not be one of them.
_CALL_VALUES = ('n', 'dt', 'horizon_s', 'answer_format', 'image', 'visual_legend',
                'history_text', 'steps', 'previous')


@dataclass(frozen=True)
class Prompt:
    """One frame's prompt. hash identifies the templates and settings (not the per-frame
    history), so that recordings and replays can tell which prompt produced a reply."""

    system: str
    user: str
    hash: str


@dataclass(frozen=True)
class CallSpec:
    """One model call of a method. text is its user template; steps the reasoning steps
    filled into $steps; uses the earlier calls whose answers it gets ($<name>_answer)."""

    name: str
    text: str
    image: bool = True
    uses: tuple[str, ...] = ()
    steps: tuple[str, ...] = ()


@dataclass(frozen=True)
class Remember:
    """Cross-frame state: the answer of `call` on the previous frame of the same run, offered
    to the next frame as $previous (text, with $answer and $age_s) when it is at most
    max_age_s old; otherwise $previous is `none`."""

    call: str
    max_age_s: float
    text: str
    none: str


@dataclass(frozen=True)
class MethodSpec:
    """A planning method: its calls in order, the one whose reply holds the actions, and
    what it carries from one frame to the next."""

    name: str
    calls: tuple[CallSpec, ...]
    actions: str
    remember: Remember | None = None

    @property
    def chained(self) -> bool:
        return len(self.calls) > 1

    @property
    def actions_index(self) -> int:
        return [c.name for c in self.calls].index(self.actions)


@dataclass(frozen=True)
class PromptTemplates:
    """The parsed template file (see config/prompts/offroad.yaml for the keys).

    methods: the reasoning steps of each single-call method; chains: every method (single-call
    ones as their one call), which is what the planner runs.
    """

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
    chains: Mapping[str, MethodSpec] = field(default_factory=dict)

    def method(self, name: str) -> MethodSpec:
        """The method called name; ValueError naming the known ones."""
        if name not in self.chains:
            raise ValueError(f'unknown method {name!r}; the templates know '
                             f'{", ".join(self.chains)}')
        return self.chains[name]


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
        raise ValueError(f'{where}: `methods` must map method names to lists of steps '
                         'or chains of calls')
    steps = {str(k): str(v) for k, v in step.items()}
    user = _text(data, 'user', where)
    method_steps: dict[str, tuple[str, ...]] = {}
    chains: dict[str, MethodSpec] = {}
    for method, definition in methods.items():
        name = str(method)
        if isinstance(definition, Mapping):
            chains[name] = _chain_from_dict(name, definition, steps, f'{where}: method {name!r}')
            continue
        if not isinstance(definition, list) or not definition:
            raise ValueError(f'{where}: method {name!r} needs a non-empty list of steps '
                             'or a mapping with `calls`')
        names = tuple(str(n) for n in definition)
        _check_steps(names, steps, f'{where}: method {name!r}')
        method_steps[name] = names
        chains[name] = MethodSpec(name=name, actions=SINGLE_CALL, calls=(
            CallSpec(name=SINGLE_CALL, text=user, image=True, steps=names),))
    templates = PromptTemplates(
        system=_text(data, 'system', where), user=user,
        image={m: str(image[m]) for m in IMAGE_MODES}, legend=_text(data, 'legend', where),
        history=_text(data, 'history', where),
        history_incomplete=_text(data, 'history_incomplete', where),
        history_empty=_text(data, 'history_empty', where),
        history_line=_text(data, 'history_line', where),
        steps=steps, methods=method_steps, chains=chains,
        version=str(data.get('version', '')), source=where)
    for name, text in _all_texts(templates):
        if not string.Template(text).is_valid():
            raise ValueError(f'{where}: template {name} has a malformed $ placeholder '
                             '(write $$ for a literal dollar)')
    return templates


def _check_steps(names: Sequence[str], steps: Mapping[str, str], where: str) -> None:
    unknown = [n for n in names if n not in steps]
    if unknown:
        raise ValueError(f'{where} names unknown steps {unknown}')


def _names(value: Any, what: str, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f'{where}: `{what}` must be a list of names')
    return tuple(value)


def _chain_from_dict(method: str, data: Mapping[str, Any], steps: Mapping[str, str],
                     where: str) -> MethodSpec:
    """A chained method: `calls` (each: name, text, image, uses, steps), `actions` (the call
    whose reply is parsed; default the last) and an optional `remember`."""
    raw_calls = data.get('calls')
    if not isinstance(raw_calls, list) or not raw_calls:
        raise ValueError(f'{where} needs a non-empty list `calls`')
    calls: list[CallSpec] = []
    for number, raw in enumerate(raw_calls, start=1):
        here = f'{where}, call {number}'
        if not isinstance(raw, Mapping):
            raise ValueError(f'{here} must be a mapping (name, text, image, uses)')
        name = raw.get('name')
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f'{here}: `name` must be an identifier, got {name!r}')
        if name in _CALL_VALUES or name in [c.name for c in calls]:
            raise ValueError(f'{here}: the name {name!r} is taken')
        here = f'{where}, call {number} ({name})'
        image = raw.get('image', True)
        if not isinstance(image, bool):
            raise ValueError(f'{here}: `image` must be true or false')
        uses = _names(raw.get('uses'), 'uses', here)
        later = [u for u in uses if u not in [c.name for c in calls]]
        if later:
            raise ValueError(f'{here} uses {later}, which are not earlier calls')
        call_steps = _names(raw.get('steps'), 'steps', here)
        _check_steps(call_steps, steps, here)
        calls.append(CallSpec(name=name, text=_text(raw, 'text', here), image=image, uses=uses,
                              steps=call_steps))
    names = [c.name for c in calls]
    actions = data.get('actions', names[-1])
    if actions not in names:
        raise ValueError(f'{where}: `actions` names no call ({actions!r}; calls: {names})')
    remember = data.get('remember')
    if remember is not None:
        remember = _remember_from_dict(remember, names, f'{where}, remember')
    return MethodSpec(name=method, calls=tuple(calls), actions=str(actions), remember=remember)


def _remember_from_dict(data: Any, names: Sequence[str], where: str) -> Remember:
    if not isinstance(data, Mapping):
        raise ValueError(f'{where} must be a mapping (call, max_age_s, text, none)')
    call = data.get('call')
    if call not in names:
        raise ValueError(f'{where}: `call` must name one of the calls {list(names)}')
    max_age = data.get('max_age_s')
    if isinstance(max_age, bool) or not isinstance(max_age, (int, float)) or not (
            math.isfinite(max_age) and max_age > 0):
        raise ValueError(f'{where}: `max_age_s` must be a positive number of seconds')
    return Remember(call=str(call), max_age_s=float(max_age), text=_text(data, 'text', where),
                    none=_text(data, 'none', where))


def _all_texts(t: PromptTemplates) -> list[tuple[str, str]]:
    texts = [('system', t.system), ('user', t.user), ('legend', t.legend),
             ('history', t.history), ('history_incomplete', t.history_incomplete),
             ('history_empty', t.history_empty), ('history_line', t.history_line)]
    texts += [(f'image.{k}', v) for k, v in t.image.items()]
    texts += [(f'step.{k}', v) for k, v in t.steps.items()]
    for spec in t.chains.values():
        if spec.chained:
            texts += [(f'methods.{spec.name}.{c.name}', c.text) for c in spec.calls]
        if spec.remember is not None:
            texts += [(f'methods.{spec.name}.remember.text', spec.remember.text),
                      (f'methods.{spec.name}.remember.none', spec.remember.none)]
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


class PromptBuilder:
    """The texts of one method's calls under fixed settings (horizon, legend, image mode).

    Everything that does not change from frame to frame is filled once here; user() then adds
    a frame's history block, the chain's earlier answers and the cross-frame state. hash names
    the method's templates and settings (every call's text, not the per-frame values).
    """

    def __init__(self, method: str, horizon_steps: int, dt_s: float,
                 legend: Legend | None, templates: PromptTemplates, *,
                 image_mode: str | None = None) -> None:
        self.spec = templates.method(method)
        if horizon_steps < 1:
            raise ValueError(f'horizon_steps must be >= 1, got {horizon_steps}')
        if not dt_s > 0:
            raise ValueError(f'dt_s must be positive, got {dt_s}')
        mode = image_mode or ('overlay' if legend is not None else 'raw')
        if mode not in IMAGE_MODES:
            raise ValueError(f'unknown image mode {mode!r}; known: {", ".join(IMAGE_MODES)}')
        self.templates = templates
        self._values = {'n': str(horizon_steps), 'dt': f'{dt_s:g}',
                        'horizon_s': f'{horizon_steps * dt_s:g}',
                        'answer_format': answer_format(horizon_steps)}
        if legend is not None and mode in ('overlay', 'mask'):
            visual_legend = _fill(templates.legend, 'legend', {'legend': legend.prompt_text()})
            visual_legend += '\n\n'
        else:
            visual_legend = ''
        self._image_values = {'image': templates.image[mode], 'visual_legend': visual_legend}
        self._steps = [self._steps_text(call) for call in self.spec.calls]
        self.system = _fill(templates.system, 'system', self._values)
        # Every call filled with marks in place of the per-frame values: a broken template
        # fails here, at start-up, and the marked texts are what the hash covers.
        marked = [self.user(i, _HASH_HISTORY_MARK,
                            {u: f'<{u} answer>' for u in call.uses}, '<previous>')
                  for i, call in enumerate(self.spec.calls)]
        remember = self.spec.remember
        if remember is not None:
            marked.append(self.previous_text('<answer>', 1.0))
            marked.append(self.previous_text(None, 0.0))
        self.hash = hashlib.sha256('\x00'.join([self.system, *marked]).encode()).hexdigest()[:12]

    def _steps_text(self, call: CallSpec) -> str:
        numbered = len(call.steps) > 1
        texts = []
        for i, name in enumerate(call.steps, start=1):
            body = _fill(self.templates.steps[name], f'step.{name}', self._values)
            texts.append(f'Step {i}. {body}' if numbered else body)
        return '\n\n'.join(texts)

    def history_block(self, history: EgoHistory) -> str:
        return history_text(history, self.templates)

    def previous_text(self, answer: str | None, age_s: float) -> str:
        """$previous: the remembered answer and its age, or the method's text for none."""
        remember = self.spec.remember
        if remember is None:
            return ''
        if answer is None:
            return _fill(remember.none, f'methods.{self.spec.name}.remember.none', self._values)
        return _fill(remember.text, f'methods.{self.spec.name}.remember.text',
                     {**self._values, 'answer': answer, 'age_s': f'{age_s:g}'})

    def user(self, index: int, history_block: str, answers: Mapping[str, str],
             previous: str) -> str:
        """The user text of call `index`, given the earlier answers it uses (by call name)."""
        call = self.spec.calls[index]
        values: dict[str, object] = {**self._values, 'history_text': history_block,
                                     'steps': self._steps[index]}
        if call.image:
            values.update(self._image_values)
        if self.spec.remember is not None:
            values['previous'] = previous
        values.update({f'{name}_answer': answers[name] for name in call.uses})
        where = 'user' if not self.spec.chained else f'methods.{self.spec.name}.{call.name}'
        return _fill(call.text, where, values)


def build_prompt(method: str, history: EgoHistory, horizon_steps: int,  # noqa: PLR0917
                 dt_s: float, legend: Legend | None, templates: PromptTemplates, *,
                 image_mode: str | None = None) -> Prompt:
    """The system and user texts of a method's first call for one frame (all of a single-call
    method; a chained method's later calls need earlier answers: see PromptBuilder).

    legend: the colour legend to explain (None: the image carries no visual prompt).
    image_mode: what the image is (overlay | mask | raw | none); by default overlay when a
    legend is given, else raw.
    """
    builder = PromptBuilder(method, horizon_steps, dt_s, legend, templates,
                            image_mode=image_mode)
    user = builder.user(0, builder.history_block(history), {}, builder.previous_text(None, 0.0))
    return Prompt(system=builder.system, user=user, hash=builder.hash)
