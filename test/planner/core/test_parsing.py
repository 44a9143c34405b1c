"""The action parser on real-looking and hostile replies; it never evaluates, never raises."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from offemma_planner import ActionLimits, ParseFailure, parse_actions
from offemma_planner.core.parsing import MAX_CHARS, format_actions

FIVE_STRAIGHT = ((0.3, 0.0),) * 5

PAPER_FIG2 = """**Prompt step1: Scene Description**
The vehicle is driving through a flat terrain with green grass and occasional water.

**Prompt step3: Intent Description**
- The vehicle should maintain its current speed and continue straight.

**Prompt step4: Generate Motion**
- [0.3, 0.0], [0.3, 0.0], [0.3, 0.0], [0.3, 0.0], [0.3, 0.0]"""

GOOD_REPLIES = [
    (PAPER_FIG2, FIVE_STRAIGHT),
    ('```python\n[(1.5, -0.01), (2, 1e-2), (2.5, +0.0), (3, 0), (3., .5E-1)]\n```',
     ((1.5, -0.01), (2.0, 0.01), (2.5, 0.0), (3.0, 0.0), (3.0, 0.05))),
    ('The history was [(1.0, 0.0), (1.2, 0.01)] and the pole is at [3, 4].\n'
     'Step 4. Motion: [(2.0, 0.02), (2.1, 0.02), (2.2, 0.0), (2.2, -0.03), (2.0, -0.05)]\n'
     'This keeps us on the trail.',
     ((2.0, 0.02), (2.1, 0.02), (2.2, 0.0), (2.2, -0.03), (2.0, -0.05))),
    ('| t (s) | speed (m/s) | curvature (1/m) |\n|---|---|---|\n| 1 | 0.3 | 0.0 |\n'
     '| 2 | 0.4 | 0.01 |\n| 3 | 0.5 | 0 |\n| 4 | 0.5 | 0 |\n| 5 | 0.5 | -0.02 |',
     ((0.3, 0.0), (0.4, 0.01), (0.5, 0.0), (0.5, 0.0), (0.5, -0.02))),
    ('| v | c |\n|:-:|:-:|\n| 1 | 0 |\n| 1 | 0 |\n| 1 | 0 |\n| 1 | 0 |\n| 1 | 0.1 |',
     ((1.0, 0.0),) * 4 + ((1.0, 0.1),)),
    ('1. (0.3, 0.0)\n2. (0.4, 0.0)\n3. (0.5, 0.01)\n4. (0.5, 0)\n5. (0.5, 0)',
     ((0.3, 0.0), (0.4, 0.0), (0.5, 0.01), (0.5, 0.0), (0.5, 0.0))),
    ('[(v1=1.0, c1=0.0), (v2=1.0, c2=0.0), (v3=1.0, c3=0.0), (v4=1.0, c4=0.0), '
     '(v5=1.0, c5=0.0)]', ((1.0, 0.0),) * 5),
    ('Reversing out: [(-1.0, 0.2), (-1.0, 0.2), (-0.5, 0), (0, 0), (0.0, 0.0)]',
     ((-1.0, 0.2), (-1.0, 0.2), (-0.5, 0.0), (0.0, 0.0), (0.0, 0.0))),
    ('[[2, 0], [2, 0], [2, 0], [2, 0], [2, 0]]', ((2.0, 0.0),) * 5),
    ('Answer: [(1.2 m/s, 0.01 1/m), (1.2 m/s, 0.01 1/m), (1.2 m/s, 0.0 1/m), '
     '(1.2 m/s, 0.0 1/m), (1.2 m/s, 0.0 1/m)]', ((1.2, 0.01),) * 2 + ((1.2, 0.0),) * 3),
    ('[(2.0; 0.0), (2.0; 0.0), (2.0; 0.0), (2.0; 0.0), (2.0; 0.0)]', ((2.0, 0.0),) * 5),
    ('unicode minus: [(2.0, \u22120.1), (2.0, \u22120.1), (2.0, 0), (2.0, 0), (2.0, 0)]',
     ((2.0, -0.1),) * 2 + ((2.0, 0.0),) * 3),
    ('Step 1: (1, 0)\nStep 2: (1, 0)\nStep 3: (1, 0)\nStep 4: (1, 0)\nStep 5: (1, 0)',
     ((1.0, 0.0),) * 5),
    ('(speed: 2.0, curvature: 0.01) (speed: 2.0, curvature: 0.01) (speed: 2.0, curvature: 0) '
     '(speed: 2.0, curvature: 0) (speed: 2.0, curvature: 0)',
     ((2.0, 0.01),) * 2 + ((2.0, 0.0),) * 3),
    ('{"actions": [[1.5, 0.0], [1.5, 0.0], [1.5, 0.0], [1.5, 0.0], [1.5, 0.0]]}',
     ((1.5, 0.0),) * 5),
    ('`(1, 0)`, `(1, 0)`, `(1, 0)`, `(1, 0)`, `(1, 0)`', ((1.0, 0.0),) * 5),
    ('(1, 0) -> (1.5, 0) -> (2, 0) \u2192 (2, 0) \u2192 (2, 0)',
     ((1.0, 0.0), (1.5, 0.0), (2.0, 0.0), (2.0, 0.0), (2.0, 0.0))),
    ('**[(2.0, 0.0) (2.0, 0.0) (2.0, 0.0) (2.0, 0.0) (2.0, 0.0)]**', ((2.0, 0.0),) * 5),
    ('| t | (v, c) |\n|---|---|\n| 1 | (2.0, 0.0) |\n| 2 | (2.0, 0.1) |\n| 3 | (2.0, 0.1) |\n'
     '| 4 | (1.5, 0) |\n| 5 s | (1.0, 0) |',
     ((2.0, 0.0), (2.0, 0.1), (2.0, 0.1), (1.5, 0.0), (1.0, 0.0))),
]


@pytest.mark.parametrize(('text', 'expected'), GOOD_REPLIES)
def test_real_looking_replies_parse(text: str, expected: tuple) -> None:
    result = parse_actions(text, 5)
    assert result.failure is None, result.detail
    assert result.actions is not None
    assert np.allclose(result.actions, expected, rtol=0, atol=1e-12)


def test_more_pairs_than_horizon_gives_the_first_n() -> None:
    text = '[(1, 0), (2, 0), (3, 0), (4, 0), (5, 0), (6, 0), (7, 0)]'
    result = parse_actions(text, 5)
    assert result.actions == ((1, 0), (2, 0), (3, 0), (4, 0), (5, 0))
    assert result.pairs_found == 7


def test_the_last_list_wins_even_if_an_earlier_one_is_long_enough() -> None:
    text = ('Last time we did [(9, 0), (9, 0), (9, 0), (9, 0), (9, 0)].\n'
            'Now: [(1, 0), (1, 0), (1, 0), (1, 0), (1, 0)]')
    assert parse_actions(text, 5).actions == ((1.0, 0.0),) * 5


def test_a_short_last_list_is_a_failure_not_a_fallback_to_an_earlier_one() -> None:
    text = ('History: [(1, 0), (1, 0), (1, 0), (1, 0), (1, 0)]\n'
            'Motion: [(2, 0), (2, 0), (2, 0)')
    result = parse_actions(text, 5)
    assert result.failure is ParseFailure.TOO_FEW_PAIRS
    assert result.actions is None
    assert result.pairs_found == 3


HOSTILE = [
    ('', ParseFailure.EMPTY),
    ('   \n\t ', ParseFailure.EMPTY),
    ('I cannot help with that.', ParseFailure.NO_LIST),
    ("__import__('os').system('rm -rf /')", ParseFailure.NO_LIST),
    ('[(nan, 0), (1, 0), (1, 0), (1, 0), (1, 0)]', ParseFailure.NON_FINITE),
    ('[(1, inf), (1, 0), (1, 0), (1, 0), (1, 0)]', ParseFailure.NON_FINITE),
    ('[(1e999, 0), (1, 0), (1, 0), (1, 0), (1, 0)]', ParseFailure.NON_FINITE),
    ('[(-Infinity, 0), (1, 0), (1, 0), (1, 0), (1, 0)]', ParseFailure.NON_FINITE),
    ('[(1, 0), (1, 0), (1, 0)]', ParseFailure.TOO_FEW_PAIRS),
    ('[(1, 0), (1, 0), (1, 0), (1, 0), (1, 0', ParseFailure.TOO_FEW_PAIRS),
    ('[[[[[[[[[[(((((((((((((', ParseFailure.NO_LIST),
    ('[(1, 2, 3), (4, 5, 6)]', ParseFailure.NO_LIST),
    ('[(v1, c1), (v2, c2), ..., (v5, c5)]', ParseFailure.NO_LIST),
    ('{"__class__": [1, 2]}', ParseFailure.TOO_FEW_PAIRS),
]


@pytest.mark.parametrize(('text', 'failure'), HOSTILE)
def test_hostile_replies_fail_with_a_typed_reason(text: str, failure: ParseFailure) -> None:
    result = parse_actions(text, 5)
    assert result.actions is None
    assert result.failure is failure
    assert result.failure.value == str(result.failure)


def test_non_text_is_a_failure() -> None:
    assert parse_actions(None, 5).failure is ParseFailure.NOT_TEXT
    assert parse_actions(b'[(1, 0)]', 1).failure is ParseFailure.NOT_TEXT


def test_limits_reject_but_never_clip() -> None:
    limits = ActionLimits(min_speed=-3.0, max_speed=15.0, max_abs_curvature=1.0)
    fast = '[(16, 0), (1, 0), (1, 0), (1, 0), (1, 0)]'
    sharp = '[(1, 0), (1, 0), (1, -1.5), (1, 0), (1, 0)]'
    backwards = '[(-4, 0), (1, 0), (1, 0), (1, 0), (1, 0)]'
    for text in (fast, sharp, backwards):
        result = parse_actions(text, 5, limits)
        assert result.failure is ParseFailure.OUT_OF_LIMITS, text
        assert parse_actions(text, 5, None).failure is None  # without limits it parses
    edge = '[(15, 1), (-3, -1), (0, 0), (1, 0), (1, 0)]'
    assert parse_actions(edge, 5, limits).failure is None


def test_limits_are_checked() -> None:
    with pytest.raises(ValueError, match='min_speed'):
        ActionLimits(min_speed=2.0, max_speed=1.0)
    with pytest.raises(ValueError, match='curvature'):
        ActionLimits(max_abs_curvature=0.0)


def test_n_must_be_positive() -> None:
    with pytest.raises(ValueError, match='n >= 1'):
        parse_actions('[(1, 0)]', 0)


def test_format_actions_round_trips() -> None:
    actions = ((1.23456789, -0.000123), (0.0, 1e-9), (-2.5, 0.5))
    parsed = parse_actions(format_actions(actions), 3).actions
    assert parsed is not None
    assert np.allclose(parsed, actions, rtol=1e-8, atol=0)


def test_huge_replies_return_quickly_and_read_the_tail() -> None:
    answer = '[(1, 0), (1, 0), (1, 0), (1, 0), (1, 0)]'
    hostile = [('x' * 5_000_000 + answer, True), ('[' + '1' * 2_000_000, False),
               ('(1,' * 1_000_000, False), ('[(1, 2)' * 500_000, True),
               ('(' * 3_000_000, False), ('1.' * 2_000_000 + ')', False),
               ('[(1, 0) ' + ' ' * 1_000_000 + '(1, 0)]', False),
               ('| 1 | 2 |\n' * 300_000, True), (answer + 'y' * 5_000_000, False)]
    for text, parses in hostile:
        start = time.perf_counter()
        result = parse_actions(text, 5, None)  # the pairs, not their range, are tested
        assert time.perf_counter() - start < 3.0, text[:20]
        assert (result.failure is None) == parses, text[:20]
    assert len(hostile[0][0]) > MAX_CHARS


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=400), st.integers(min_value=1, max_value=8))
def test_random_unicode_never_raises(text: str, n: int) -> None:
    result = parse_actions(text, n)
    assert (result.actions is None) != (result.failure is None)
    if result.actions is not None:
        assert len(result.actions) == n


_TOKENS = st.sampled_from(['[', ']', '(', ')', ',', ';', ' ', '\n', '|', '-', '+', '.', 'e',
                           '1', '0', '9', '3.5', 'nan', 'inf', 'v=', 'c:', 'm/s', '```',
                           '1e999', '-0.1', '*', 'Step 1:', '2.', ' 1)', ' t=1s:', '`', '"',
                           '->', 'speed (', '| v | c |\n', '| 1 | 2 |\n'])


@settings(max_examples=400, deadline=None)
@given(st.lists(_TOKENS, max_size=120), st.integers(min_value=1, max_value=6))
def test_bracket_soup_never_raises_and_results_are_sane(tokens: list[str], n: int) -> None:
    limits = ActionLimits(min_speed=-3.0, max_speed=15.0, max_abs_curvature=1.0)
    result = parse_actions(''.join(tokens), n, limits)
    if result.actions is not None:
        assert len(result.actions) == n
        for v, c in result.actions:
            assert -3.0 <= v <= 15.0
            assert abs(c) <= 1.0
    else:
        assert isinstance(result.failure, ParseFailure)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 15), st.floats(-1, 1)), min_size=1, max_size=10),
       st.text(max_size=60).filter(lambda s: '(' not in s and '[' not in s and '|' not in s))
def test_any_formatted_answer_after_prose_parses_back(actions: list, prose: str) -> None:
    text = prose + '\n' + format_actions(actions)
    result = parse_actions(text, len(actions))
    assert result.failure is None, (text, result.detail)
    assert np.allclose(result.actions, actions, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize('gap', [' 1)', ' t=1s:', ' 1.', '  1)', ' step 1:', ' 1 ', ', ,'])
def test_ambiguous_gaps_between_pairs_do_not_backtrack(gap: str) -> None:
    text = ('(1, 0)' + (gap * 60)[:58] + 'x') * 1500
    start = time.perf_counter()
    assert parse_actions(text, 5).failure is ParseFailure.TOO_FEW_PAIRS
    assert time.perf_counter() - start < 1.0


@settings(max_examples=40, deadline=None)
@given(st.lists(_TOKENS, min_size=1, max_size=30),
       st.integers(min_value=200, max_value=5000))
def test_repeated_patterns_stay_fast(tokens: list[str], repeat: int) -> None:
    text = (''.join(tokens) * repeat)[:2 * MAX_CHARS]
    start = time.perf_counter()
    parse_actions(text, 5)
    assert time.perf_counter() - start < 2.0
