"""The value checks a manifest's numbers and names pass at load, ROS-free.

A hand-edited manifest used to pass the load check and break the suite at its end: a NaN in
the report, a 1e-10 s step allocating hundreds of GiB, 7.5 truncated to a frame index, `true`
taken for 1.0, a case id of `../../x` written outside --out. Each number is checked here for
its type (a bool is no number, a float no integer), finiteness and a sane range, so that what
loads is what the builder could have written.
"""

from __future__ import annotations

import math
import re
from typing import Any

#: a case id is a plain name: it names a folder under the replay's OUT/cases/
PLAIN_NAME = re.compile(r'[A-Za-z0-9][A-Za-z0-9_.-]{0,127}')
MAX_FRAMES = 10_000          # camera frames of one case
MAX_SAMPLES = 10_000         # horizon_s / step_s: the scorer's time samples of a plan
MIN_STEP_S = 1e-3
MAX_SECONDS = 60.0           # horizon, lead-in, tail
MAX_COORDINATE_M = 1e7       # odometry-frame x, y (a UTM easting fits)
MAX_SIZE_M = 100.0           # an obstacle's height, radius, length, depth; offsets
MAX_SPEED_MPS = 50.0
MAX_AHEAD_M = 1000.0         # how far ahead an obstacle is placed


def number(value: Any, what: str, low: float = -math.inf, high: float = math.inf, *,
           low_open: bool = False) -> float:
    """`value` as a float in [low, high] ((low, high] when low_open); ValueError naming
    `what` when it is a bool, not a number, NaN, infinite or out of the range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{what} must be a number, not {value!r}')
    if not math.isfinite(value):
        raise ValueError(f'{what} must be finite, not {value!r}')
    if value < low or value > high or (low_open and value == low):
        bracket = '(' if low_open else '['
        raise ValueError(f'{what} must be in {bracket}{low:g}, {high:g}], not {value!r}')
    return float(value)


def integer(value: Any, what: str, low: int | None = None, high: int | None = None) -> int:
    """`value` as an int in [low, high]; ValueError for a bool, a float (7.5 or 7.0) or a
    value out of the range."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{what} must be an integer, not {value!r}')
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f'{what} must be {low if low is not None else "..."} to '
                         f'{high if high is not None else "..."}, not {value!r}')
    return value


def plain_name(value: Any, what: str) -> str:
    """`value` when it is a plain file name (letters, digits, `_`, `.`, `-`; no `/`, not
    starting with `.`): what may name a folder under --out."""
    if not isinstance(value, str) or not PLAIN_NAME.fullmatch(value):
        raise ValueError(f'{what} {value!r} must be a plain name (letters, digits, _ . -; '
                         'no / and not starting with .)')
    return value


def obstacle_numbers(data: dict[str, Any]) -> None:
    """An obstacle line's numbers, checked in place of Obstacle's annotations."""
    for key in ('x', 'y'):
        number(data.get(key), f'obstacle {key}', -MAX_COORDINATE_M, MAX_COORDINATE_M)
    number(data.get('t_ref'), 'obstacle t_ref')
    number(data.get('height'), 'obstacle height', 0.0, MAX_SIZE_M, low_open=True)
    for key in ('radius', 'length', 'depth'):
        number(data.get(key, 0.0), f'obstacle {key}', 0.0, MAX_SIZE_M)
    number(data.get('yaw', 0.0), 'obstacle yaw', -2 * math.pi, 2 * math.pi)
    for key in ('vx', 'vy'):
        number(data.get(key, 0.0), f'obstacle {key}', -MAX_SPEED_MPS, MAX_SPEED_MPS)
    if data.get('onset') is not None:
        number(data['onset'], 'obstacle onset')


def case_values(data: dict[str, Any]) -> None:
    """A case line's names and numbers (the obstacle's apart), checked before it is built."""
    plain_name(data.get('case_id'), 'case_id')
    for key in ('scene_type', 'bag', 'fmt'):
        if key in data and not isinstance(data[key], str):
            raise ValueError(f'{key} must be a string, not {data[key]!r}')
    sources = data.get('sources')
    if not isinstance(sources, list) or not all(isinstance(s, str) and s for s in sources):
        raise ValueError('sources must be a list of bag paths')
    integer(data.get('seed'), 'seed', 0)
    start = integer(data.get('start_ns'), 'start_ns', 0)
    integer(data.get('end_ns'), 'end_ns', start)
    frames = integer(data.get('frames'), 'frames', 1, MAX_FRAMES)
    decisions = data.get('decision_frames')
    if not isinstance(decisions, list) or not decisions:
        raise ValueError('decision_frames must be a list of frame indices')
    for item in decisions:
        integer(item, 'decision_frames', 0, frames - 1)
    number(data.get('anchor_stamp'), 'anchor_stamp')
    number(data.get('image_scale', 1.0), 'image_scale', 0.0, 1.0, low_open=True)
    number(data.get('lateral_offset_m', 0.0), 'lateral_offset_m', -MAX_SIZE_M, MAX_SIZE_M)
    if data.get('suite_seed') is not None:
        integer(data['suite_seed'], 'suite_seed', 0)
    if data.get('blind_avoids') is not None and not isinstance(data['blind_avoids'], bool):
        raise ValueError(f'blind_avoids must be true or false, not {data["blind_avoids"]!r}')
    if data.get('person_sha256') is not None and not isinstance(data['person_sha256'], str):
        raise ValueError('person_sha256 must be a string')
