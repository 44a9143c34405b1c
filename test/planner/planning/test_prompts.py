"""Prompt templates from config/prompts: steps per method, legend, history, answer format."""

from __future__ import annotations

import dataclasses
import re

import pytest

from offemma_msgs_py import EgoState, load_legend
from offemma_msgs_py.config import load_yaml
from offemma_planner import EgoHistory, build_history, parse_actions
from offemma_planner.planning.prompts import (
    DEFAULT_TEMPLATES,
    PromptBuilder,
    answer_format,
    build_prompt,
    history_text,
    load_templates,
    templates_from_dict,
)

HISTORY = EgoHistory(times=(-2.0, -1.0, 0.0), speeds=(1.0, 1.25, 1.5),
                     curvatures=(0.0, 0.012, -0.02), complete=True)


@pytest.fixture(scope='module')
def templates():
    return load_templates()


def test_cot_methods_ask_the_four_steps_in_order(templates) -> None:
    for method in ('cot-sc', 'cot'):
        user = build_prompt(method, HISTORY, 5, 1.0, load_legend(), templates).user
        positions = [user.find(f'Step {i}. {name}') for i, name in
                     enumerate(('Scene description', 'Object description',
                                'Intention description', 'Driving action prediction'),
                               start=1)]
        assert -1 not in positions, user
        assert positions == sorted(positions)
        assert '[(v1, c1), (v2, c2), ..., (v5, c5)]' in user
        assert 'next 5 seconds as 5 pairs' in user


def test_zero_shot_asks_for_the_motion_only(templates) -> None:
    user = build_prompt('zero-shot', HISTORY, 6, 0.5, None, templates).user
    assert 'Scene description' not in user and 'Step 1' not in user
    assert 'next 3 seconds as 6 pairs' in user
    assert 'one pair per 0.5 s' in user
    assert '(v6, c6)' in user


def test_legend_only_when_the_image_carries_the_visual_prompt(templates) -> None:
    legend = load_legend()
    with_vp = build_prompt('cot-sc', HISTORY, 5, 1.0, legend, templates).user
    for line in legend.prompt_text().splitlines():
        assert line in with_vp
    assert 'visual prompt' in with_vp
    mask = build_prompt('cot-sc', HISTORY, 5, 1.0, legend, templates, image_mode='mask').user
    assert 'segmentation mask' in mask and legend.prompt_text() in mask
    for mode in ('raw', 'none'):
        plain = build_prompt('cot-sc', HISTORY, 5, 1.0, legend, templates, image_mode=mode).user
        assert 'RGB' not in plain
    assert 'RGB' not in build_prompt('cot-sc', HISTORY, 5, 1.0, None, templates).user


def test_history_as_text(templates) -> None:
    text = history_text(HISTORY, templates)
    assert 't = -2 s: speed 1.00 m/s, curvature 0.000 1/m' in text
    assert 't = 0 s: speed 1.50 m/s, curvature -0.020 1/m' in text
    assert 'did not cover' not in text
    partial = dataclasses.replace(HISTORY, complete=False)
    assert 'did not cover' in history_text(partial, templates)
    assert history_text(EgoHistory((), (), (), False), templates) == templates.history_empty


def test_history_text_of_a_built_history(templates) -> None:
    states = [EgoState(stamp=t / 10, x=0, y=0, yaw=0, speed=2.0, yaw_rate=0.1)
              for t in range(60)]
    text = history_text(build_history(states, 5.9), templates)
    assert 't = 0 s: speed 2.00 m/s, curvature 0.050 1/m' in text
    assert 't = -4 s:' in text and '-0 s' not in text


def test_the_prompt_never_contains_a_parsable_answer(templates) -> None:
    """The answer template and the history must not be mistaken for a motion list."""
    for method in ('cot-sc', 'zero-shot'):
        prompt = build_prompt(method, HISTORY, 5, 1.0, load_legend(), templates)
        assert parse_actions(prompt.system + prompt.user, 1).actions is None


def test_hash_is_stable_short_and_ignores_the_history(templates) -> None:
    legend = load_legend()
    a = build_prompt('cot-sc', HISTORY, 5, 1.0, legend, templates)
    b = build_prompt('cot-sc', dataclasses.replace(HISTORY, speeds=(3.0, 3.0, 3.0)), 5, 1.0,
                     legend, templates)
    assert a.user != b.user
    assert a.hash == b.hash
    assert re.fullmatch(r'[0-9a-f]{12}', a.hash)
    # cot and cot-sc ask the same question (they differ in N): same text, same hash
    assert build_prompt('cot', HISTORY, 5, 1.0, legend, templates).hash == a.hash
    others = {build_prompt('zero-shot', HISTORY, 5, 1.0, legend, templates).hash,
              build_prompt('cot-sc', HISTORY, 4, 1.0, legend, templates).hash,
              build_prompt('cot-sc', HISTORY, 5, 1.0, None, templates).hash}
    assert a.hash not in others and len(others) == 3


def test_bad_calls(templates) -> None:
    with pytest.raises(ValueError, match='unknown method'):
        build_prompt('tree-of-thought', HISTORY, 5, 1.0, None, templates)
    with pytest.raises(ValueError, match='image mode'):
        build_prompt('cot', HISTORY, 5, 1.0, None, templates, image_mode='thermal')
    with pytest.raises(ValueError, match='horizon_steps'):
        build_prompt('cot', HISTORY, 0, 1.0, None, templates)
    assert answer_format(2) == '[(v1, c1), (v2, c2)]'


def _template_data() -> dict:
    return load_yaml(DEFAULT_TEMPLATES)


def test_broken_template_files_are_refused() -> None:
    data = _template_data()
    no_motion = {**data, 'methods': {**data['methods'], 'cot': ['scene', 'flying']}}
    with pytest.raises(ValueError, match='unknown steps'):
        templates_from_dict(no_motion)
    bad_dollar = {**data, 'system': 'costs $ 5'}
    with pytest.raises(ValueError, match='placeholder'):
        templates_from_dict(bad_dollar)
    missing = {k: v for k, v in data.items() if k != 'history_line'}
    with pytest.raises(ValueError, match='history_line'):
        templates_from_dict(missing)
    unknown = templates_from_dict({**data, 'system': 'hello $nobody'})
    with pytest.raises(ValueError, match=r'unknown placeholder \$nobody'):
        build_prompt('cot', HISTORY, 5, 1.0, None, unknown)


def test_placeholders_are_substituted_never_evaluated() -> None:
    data = _template_data()
    sneaky = templates_from_dict({**data, 'system': "{n.__class__} $$n ${n} {__import__('os')}"})
    system = build_prompt('cot', HISTORY, 5, 1.0, None, sneaky).system
    assert system == "{n.__class__} $n 5 {__import__('os')}"


def test_the_chained_methods_follow_their_sources(templates) -> None:
    """openemma: scene, objects, intent (given the previous one), motion from all three and
    the history; lightemma: scene, intent from it and the history, motion from both."""
    openemma, lightemma = templates.method('openemma'), templates.method('lightemma')
    assert [(c.name, c.uses) for c in openemma.calls] == [
        ('scene', ()), ('objects', ('scene',)), ('intent', ('scene', 'objects')),
        ('motion', ('scene', 'objects', 'intent'))]
    assert [(c.name, c.uses) for c in lightemma.calls] == [
        ('scene', ()), ('intent', ('scene',)), ('motion', ('scene', 'intent'))]
    assert openemma.actions == lightemma.actions == 'motion'
    assert openemma.remember is not None and openemma.remember.call == 'intent'
    assert lightemma.remember is None
    for spec in (openemma, lightemma):
        builder = PromptBuilder(spec.name, 5, 1.0, load_legend(), templates)
        answers = {c.name: f'<{c.name}>' for c in spec.calls}
        users = [builder.user(i, builder.history_block(HISTORY), answers, '<previous>')
                 for i in range(len(spec.calls))]
        # only the motion call asks for the answer format; no prompt holds a parsable list
        assert ['(v5, c5)' in u for u in users] == [False] * (len(users) - 1) + [True]
        for user in users:
            assert parse_actions(builder.system + user, 1).actions is None
            assert 'RGB' in user  # overlay: every call sends the image, and its legend
        assert 't = -2 s: speed 1.00 m/s' in users[-1]
        assert 't = -2 s: speed 1.00 m/s' not in users[0]  # a scene description only
    intent = PromptBuilder('openemma', 5, 1.0, None, templates)
    assert '2.5 s ago your intent was: go left' in intent.previous_text('go left', 2.5)
    assert 'no earlier intent' in intent.previous_text(None, 0.0)


def test_single_call_methods_are_one_call_of_the_same_machinery(templates) -> None:
    for method in ('zero-shot', 'cot', 'cot-sc'):
        spec = templates.method(method)
        assert not spec.chained and spec.calls[0].steps == templates.methods[method]
        builder = PromptBuilder(method, 5, 1.0, None, templates)
        assert builder.hash == build_prompt(method, HISTORY, 5, 1.0, None, templates).hash
