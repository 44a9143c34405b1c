"""Model text -> (speed m/s, curvature 1/m) actions, without ever evaluating the text.

The contract: the answer is the LAST motion list in the reply (the reasoning comes first and
may quote the history or other bracketed numbers). A motion list is a run of pairs
`(v, c)` or `[v, c]` separated only by commas, semicolons, whitespace, bullets or outer
brackets; a markdown table with speed and curvature columns counts too. More than n pairs:
the first n are the plan. Fewer, non-finite numbers or values outside the limits: a typed
failure. Any string is accepted and the time spent is bounded (only the tail of a huge reply
is read), so a parser failure is always a counted, reported failure, never an exception.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

#: Replies longer than this are cut to their last MAX_CHARS characters (the answer is last).
MAX_CHARS = 100_000

_NUM = r'[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf(?:inity)?)'
_LABEL = r'(?:[A-Za-z_][A-Za-z_0-9]{0,15}\s{0,3}[=:]\s{0,3})?'
_UNIT = r'(?:\s{0,3}(?:m/s|1/m|/m|m\^-1|rad/m))?'
_PAIR = re.compile(
    r'[\[(]\s{0,10}' + _LABEL + r'(' + _NUM + r')' + _UNIT + r'\s{0,10}[,;]\s{0,10}'
    + _LABEL + r'(' + _NUM + r')' + _UNIT + r'\s{0,10}[\])]',
    re.IGNORECASE)
# What may stand between two pairs of one list: separators, bullets, arrows, quotes and
# backticks, outer brackets, table bars, and list numbering such as "2.", "Step 3:" or a
# table's "| 4 |" step column.
# Checked only on short gaps, and without a repeated alternation (which could backtrack
# exponentially): numbering is removed first, then every character left must be a separator.
_NUMBERING = re.compile(r'(?:step|t|second)?\s?=?\s?\d{1,2}\s?s?[.):]'
                        r'|\|\s{0,3}\d{1,2}(?:\.\d)?\s{0,3}s?\s{0,3}(?=\|)', re.IGNORECASE)
_SEPARATORS = frozenset(',;-*\u2022\u2192[]()|>`"\'')
_MAX_GAP = 60
_TABLE_ROW = re.compile(r'^\s{0,8}\|(.*)\|\s*$')
_NUM_CELL = re.compile(r'\s*(' + _NUM + r')' + _UNIT + r'\s*', re.IGNORECASE)
_TRANSLATE = str.maketrans({'\u2212': '-', '\u2013': '-', '\uff0c': ',', '\uff08': '(',
                            '\uff09': ')', '\u00a0': ' '})


class ParseFailure(str, enum.Enum):
    """Why a reply gave no actions (the value is what records and counters show)."""

    EMPTY = 'empty'                    # no text at all (or only whitespace)
    NO_LIST = 'no_list'                # no (v, c) pair anywhere
    TOO_FEW_PAIRS = 'too_few_pairs'    # the last list is shorter than the horizon
    NON_FINITE = 'non_finite'          # nan, inf or an overflowing number such as 1e999
    OUT_OF_LIMITS = 'out_of_limits'    # a speed or curvature beyond ActionLimits
    NOT_TEXT = 'not_text'              # the backend gave something that is not a string

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class ActionLimits:
    """What a parsed action must respect (config limits.*); outside -> the chain fails."""

    min_speed: float = -3.0
    max_speed: float = 15.0
    max_abs_curvature: float = 1.0

    def __post_init__(self) -> None:
        values = (self.min_speed, self.max_speed, self.max_abs_curvature)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f'action limits must be finite: {self}')
        if self.min_speed > self.max_speed:
            raise ValueError(f'min_speed {self.min_speed} > max_speed {self.max_speed}')
        if self.max_abs_curvature <= 0:
            raise ValueError(f'max_abs_curvature must be positive, got {self.max_abs_curvature}')

    def violation(self, v: float, c: float) -> str | None:
        if not self.min_speed <= v <= self.max_speed:
            return f'speed {v} outside [{self.min_speed}, {self.max_speed}] m/s'
        if abs(c) > self.max_abs_curvature:
            return f'curvature {c} beyond +-{self.max_abs_curvature} 1/m'
        return None


#: The limits parse_actions applies unless told otherwise (config limits.* has the same values).
DEFAULT_LIMITS = ActionLimits()


@dataclass(frozen=True)
class ParseResult:
    """actions: n (v, c) pairs, or None with failure set (and detail saying more)."""

    actions: tuple[tuple[float, float], ...] | None
    failure: ParseFailure | None
    detail: str = ''
    pairs_found: int = 0

    @property
    def ok(self) -> bool:
        return self.failure is None


@dataclass(frozen=True)
class _Candidate:
    end: int
    pairs: list[tuple[str, str]]


def _is_joiner(gap: str) -> bool:
    return all(ch in _SEPARATORS or ch.isspace() for ch in _NUMBERING.sub('', gap))


def _bracket_lists(text: str) -> list[_Candidate]:
    """Runs of consecutive bracketed pairs, in text order."""
    runs: list[_Candidate] = []
    current: list[tuple[str, str]] = []
    last_end = -1
    for match in _PAIR.finditer(text):
        joined = last_end >= 0 and match.start() - last_end <= _MAX_GAP \
            and _is_joiner(text[last_end:match.start()])
        if current and not joined:
            runs.append(_Candidate(last_end, current))
            current = []
        current.append((match.group(1), match.group(2)))
        last_end = match.end()
    if current:
        runs.append(_Candidate(last_end, current))
    return runs


def _column(headers: list[str], names: tuple[str, ...], short: str) -> int | None:
    for i, header in enumerate(headers):
        h = header.strip().lower().strip('*` ')
        if any(name in h for name in names) or re.fullmatch(short + r'(?:_?\w{0,3})?'
                                                            r'(?:\s*\(.*\))?', h):
            return i
    return None


def _table_lists(text: str) -> list[_Candidate]:
    """Markdown tables: a header naming speed and curvature columns, or two-number rows."""
    runs: list[_Candidate] = []
    headers: list[str] | None = None
    named: tuple[int | None, int | None] = (None, None)
    pairs: list[tuple[str, str]] = []
    end = 0
    offset = 0

    def close() -> None:
        nonlocal pairs, headers
        if pairs:
            runs.append(_Candidate(end, pairs))
        pairs, headers = [], None

    for line in text.splitlines(keepends=True):
        start = offset
        offset += len(line)
        row = _TABLE_ROW.match(line)
        if row is None:
            close()
            continue
        cells = row.group(1).split('|')
        if all(set(c.strip()) <= set('-: ') for c in cells):
            continue  # the |---|---| rule
        numbers = [_NUM_CELL.fullmatch(c) for c in cells]
        if not any(numbers):
            close()
            headers = cells
            named = (_column(headers, ('speed', 'velocity'), 'v'), _column(headers, ('curv',), 'c'))
            continue
        v_col = c_col = None
        if headers is not None and len(headers) == len(cells):
            v_col, c_col = named
        if v_col is None or c_col is None:
            numeric = [i for i, m in enumerate(numbers) if m]
            if len(numeric) != 2:
                continue
            v_col, c_col = numeric
        v_match, c_match = numbers[v_col], numbers[c_col]
        if v_match and c_match:
            pairs.append((v_match.group(1), c_match.group(1)))
            end = start + len(line)
    close()
    return runs


def _to_float(token: str) -> float:
    try:
        return float(token)
    except (ValueError, OverflowError):
        return math.nan


def parse_actions(text: object, n: int,
                  limits: ActionLimits | None = DEFAULT_LIMITS) -> ParseResult:
    """The first n (v, c) pairs of the last motion list in text; never raises for any text.

    Actions outside `limits` fail (the safe defaults unless given; a speed of 1e308 is a
    number but not a plan); only an explicit limits=None skips the range check. n < 1 is a
    programming error and raises ValueError.
    """
    if n < 1:
        raise ValueError(f'parse_actions needs n >= 1, got {n}')
    if not isinstance(text, str):
        return ParseResult(None, ParseFailure.NOT_TEXT, f'reply is {type(text).__name__}')
    if not text.strip():
        return ParseResult(None, ParseFailure.EMPTY, 'empty reply')
    if len(text) > MAX_CHARS:
        text = text[-MAX_CHARS:]
    text = text.translate(_TRANSLATE)
    candidates = _bracket_lists(text) + _table_lists(text)
    if not candidates:
        return ParseResult(None, ParseFailure.NO_LIST, 'no (v, c) pair in the reply')
    answer = max(candidates, key=lambda c: c.end)
    found = len(answer.pairs)
    if found < n:
        return ParseResult(None, ParseFailure.TOO_FEW_PAIRS,
                           f'last motion list has {found} pairs, need {n}', found)
    actions = tuple((_to_float(v), _to_float(c)) for v, c in answer.pairs[:n])
    for i, (v, c) in enumerate(actions):
        if not (math.isfinite(v) and math.isfinite(c)):
            return ParseResult(None, ParseFailure.NON_FINITE,
                               f'pair {i + 1} is not finite: ({v}, {c})', found)
        if limits is not None:
            problem = limits.violation(v, c)
            if problem:
                return ParseResult(None, ParseFailure.OUT_OF_LIMITS, f'pair {i + 1}: {problem}',
                                   found)
    return ParseResult(actions, None, '', found)


def format_actions(actions: tuple[tuple[float, float], ...] | list[tuple[float, float]]) -> str:
    """The answer format the prompt asks for: [(v1, c1), ..., (vn, cn)]."""
    return '[' + ', '.join(f'({v:.9g}, {c:.9g})' for v, c in actions) + ']'
