"""(speed, curvature) actions -> trajectory: the paper's equations 1-5, integrated exactly.

Each action holds for one step of dt seconds, so over that step the vehicle drives an arc of
length s = v*dt whose heading turns by c*s (a straight line when c = 0). Integrating eqs. 2-5
in closed form gives, with d = c*s:

    dx = s * (cos th * sin(d)/d - sin th * (1 - cos d)/d)
    dy = s * (sin th * sin(d)/d + cos th * (1 - cos d)/d)

sin(d)/d and (1 - cos d)/d = sin(d/2) * sin(d/2)/(d/2) are evaluated through numpy's sinc,
which is exact at d = 0 and free of the cancellation that (sin(th + d) - sin th)/c suffers
for tiny curvature. Frame: x forward, y left, heading 0 at t0 (the base frame at the stamp).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _checked(actions: Sequence[Sequence[float]] | np.ndarray, dt: float) -> np.ndarray:
    array = np.asarray(actions, dtype=float)
    if array.size == 0:
        return array.reshape(0, 2)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f'actions must be (n, 2) speed/curvature pairs, got shape {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError('actions must be finite')
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be a positive number of seconds, got {dt!r}')
    return array


def integrate_poses(actions: Sequence[Sequence[float]] | np.ndarray, dt: float) -> np.ndarray:
    """(n, 3) x, y, heading after each step (the pose at t0 = 0 is not included)."""
    array = _checked(actions, dt)
    if len(array) == 0:
        return np.zeros((0, 3))
    speed, curvature = array[:, 0], array[:, 1]
    arc = speed * dt                       # signed distance driven in each step
    turn = curvature * arc                 # eq. 1: heading change over the step
    heading_after = np.cumsum(turn)
    heading_before = heading_after - turn
    sin_over = np.sinc(turn / np.pi)                           # sin(d)/d
    one_minus_cos_over = np.sin(turn / 2.0) * np.sinc(turn / (2.0 * np.pi))  # (1-cos d)/d
    cos_h, sin_h = np.cos(heading_before), np.sin(heading_before)
    dx = arc * (cos_h * sin_over - sin_h * one_minus_cos_over)
    dy = arc * (sin_h * sin_over + cos_h * one_minus_cos_over)
    return np.column_stack([np.cumsum(dx), np.cumsum(dy), heading_after])


def integrate_actions(actions: Sequence[Sequence[float]] | np.ndarray, dt: float) -> np.ndarray:
    """(n, 2) x, y after each step of piecewise-constant (v m/s, c 1/m) actions."""
    return integrate_poses(actions, dt)[:, :2].copy()
