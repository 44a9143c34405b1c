"""The footprint the guard sweeps along a plan: rows of ground samples, ROS-free.

A plan is points `dt_s` apart; the vehicle (and the scenario scorer) drives the arc from
each point to the next that carries the heading on. The sweep follows those arcs, cut into
pieces no longer than `step_m`, and puts a row every `step_m` along them: the front line
(`lateral` offsets across, `front_m` ahead of base_link) and the line across base_link
where base_link is when the front reaches the row (the inner side on a curve).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class FootprintSamples:
    """The swept footprints of T trajectories of n steps, padded to M rows each: (T, M, k, 2)
    ground points in the base frame (M along each path, k across it); per row (T, M) the
    path distance s, the base_link distance driven when the footprint's front reaches the
    row, the row's 0-based step and time, and whether it is a real row or padding."""

    points: np.ndarray
    s: np.ndarray
    base_distance: np.ndarray
    step: np.ndarray
    t_s: np.ndarray
    valid: np.ndarray


def _joined(a: FootprintSamples, b: FootprintSamples) -> FootprintSamples:
    """The rows of both, a's first."""
    return FootprintSamples(*(np.concatenate([x, y], axis=1) for x, y in (
        (a.points, b.points), (a.s, b.s), (a.base_distance, b.base_distance),
        (a.step, b.step), (a.t_s, b.t_s), (a.valid, b.valid))))


def _longest_step(xy: np.ndarray) -> float:
    """The longest step of a (T, n, 2) stack of paths from the origin."""
    if xy.size == 0:
        return 0.0
    full = np.concatenate([np.zeros((xy.shape[0], 1, 2)), xy], axis=1)
    return float(np.hypot(*np.diff(full, axis=1).transpose(2, 0, 1)).max())


def _arcs(xy: np.ndarray, pieces: int) -> np.ndarray:
    """(T, n * pieces, 2): each step of the paths driven as the arc from its point to the
    next at the heading carried on (the chord points half way through the turn), cut into
    `pieces` equal parts; the points of the paths are kept."""
    count, n = xy.shape[:2]
    out = np.empty((count, n * pieces, 2))
    point, heading = np.zeros((count, 2)), np.zeros(count)
    fractions = np.arange(1, pieces + 1) / pieces
    for i in range(n):
        chord = xy[:, i] - point
        length = np.hypot(chord[:, 0], chord[:, 1])
        direction = np.arctan2(chord[:, 1], chord[:, 0])
        turn = np.where(length > 1e-9, 2.0 * np.remainder(
            direction - heading + np.pi, 2.0 * np.pi) - 2.0 * np.pi, 0.0)
        # a chord more than 45 degrees off the heading is no arc a vehicle drives (and one
        # that points back has no finite arc): the chord itself, its heading taken
        straight = np.abs(turn) > np.pi / 2.0
        heading = np.where(straight, direction, heading)
        turn = np.where(straight, 0.0, turn)
        arc = length / np.sinc(turn / (2.0 * np.pi))
        part_arc = arc[:, None] * fractions                   # (T, pieces)
        part_turn = turn[:, None] * fractions
        sin_over = np.sinc(part_turn / np.pi)
        one_minus = np.sin(part_turn / 2.0) * np.sinc(part_turn / (2.0 * np.pi))
        c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
        out[:, i * pieces:(i + 1) * pieces, 0] = point[:, :1] + part_arc * (
            c * sin_over - s * one_minus)
        out[:, i * pieces:(i + 1) * pieces, 1] = point[:, 1:] + part_arc * (
            s * sin_over + c * one_minus)
        out[:, (i + 1) * pieces - 1] = xy[:, i]
        point, heading = xy[:, i], heading + turn
    return out


def sweep_footprints(trajectories: np.ndarray, dt_s: float, *, front_m: float, step_m: float,
                     lateral: np.ndarray) -> FootprintSamples:
    """Sweep the footprint along each (n, 2) path of a (T, n, 2) stack, from the origin,
    out to the front of the vehicle at the path's end. A path is driven as the scenario
    scorer and the kinematic model drive it: an arc from point to point, the heading
    carried on (a chord of 3 m at 0.3 1/m is 0.34 m inside its arc). Each row has the
    front line and, where the vehicle's base_link is when the front reaches the row, the
    line across base_link: on a curve the middle of the inner side passes nearest the
    centre, inside what the front line sweeps."""
    xy = np.asarray(trajectories, dtype=float)
    n = xy.shape[1]
    pieces = max(1, math.ceil(_longest_step(xy) / step_m - 1e-9))
    dense = _arcs(xy, pieces) if pieces > 1 and n else xy
    front_rows, base_rows = _swept(dense, dt_s / pieces, front_m=front_m, step_m=step_m,
                                   lateral=lateral)
    rows = _joined(front_rows, base_rows)
    return replace(rows, step=rows.step // pieces)


def _swept(xy: np.ndarray, dt_s: float, *, front_m: float, step_m: float,
           lateral: np.ndarray) -> tuple[FootprintSamples, FootprintSamples]:
    """The front-line rows along a polyline, and the base_link line of each row."""
    count, n = xy.shape[:2]
    path = np.zeros((count, n + 1, 2))
    path[:, 1:] = xy
    seg = path[:, 1:] - path[:, :-1]
    seg_len = np.hypot(seg[..., 0], seg[..., 1])
    cum = np.zeros((count, n + 1))
    np.cumsum(seg_len, axis=1, out=cum[:, 1:])
    rows = np.arange(count)[:, None]
    # A segment with no length keeps the heading before it (0 at the start).
    last = np.maximum.accumulate(np.where(seg_len > 1e-9, np.arange(n), -1), axis=1)
    heading = np.arctan2(seg[..., 1], seg[..., 0])[rows, np.maximum(last, 0)]
    heading[last < 0] = 0.0
    end = cum[:, -1:] + front_m
    grid = np.arange(int(float(end.max()) / step_m + 1e-9) + 2) * step_m
    # rows every step_m up to the end, then one row at the end itself
    valid = (grid <= end + 1e-9) | (grid - step_m < end - 1e-9)
    s = np.minimum(grid, end)
    base = np.maximum(s - front_m, 0.0)
    step = (cum[:, None, 1:-1] < base[..., None] - 1e-9).sum(axis=2)
    fraction = np.clip((base - cum[rows, step]) / np.maximum(seg_len[rows, step], 1e-9),
                       0.0, 1.0)
    t_s = (step + fraction) * dt_s

    def line_at(distance: np.ndarray) -> np.ndarray:
        seg_index = (cum[:, None, 1:-1] <= distance[..., None]).sum(axis=2)
        h = heading[rows, seg_index]
        along = distance - cum[rows, seg_index]
        cos_h, sin_h = np.cos(h), np.sin(h)
        points = np.empty((*distance.shape, len(lateral), 2))
        points[..., 0] = (path[rows, seg_index, 0] + along * cos_h)[..., None]
        points[..., 0] -= lateral * sin_h[..., None]
        points[..., 1] = (path[rows, seg_index, 1] + along * sin_h)[..., None]
        points[..., 1] += lateral * cos_h[..., None]
        return points

    front_rows = FootprintSamples(points=line_at(s), s=s, base_distance=base, step=step,
                                  t_s=t_s, valid=valid)
    # s of a base row is its own distance: under the vehicle now while below front
    base_rows = FootprintSamples(points=line_at(base), s=base, base_distance=base,
                                 step=step, t_s=t_s, valid=valid & (base > 0.0))
    return front_rows, base_rows


__all__ = ['FootprintSamples', 'sweep_footprints']
