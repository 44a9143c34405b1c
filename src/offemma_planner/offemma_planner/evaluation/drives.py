"""Smooth planar drives with exactly known poses: the ground truth of generated bags.

A drive is a constant speed and a curvature profile over time; the heading is integrated in
closed form, the position numerically on a 1 ms grid (errors far below a millimetre), so the
odometry a generated bag holds is the true motion of its camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DRIVE_KINDS = ('straight', 'arc', 's-curve')
_GRID_DT = 1e-3


@dataclass(frozen=True)
class DriveSamples:
    """Poses and body-frame velocities at the requested times (world frame 'odom')."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray


@dataclass(frozen=True)
class Drive:
    """kind: straight | arc (constant curvature) | s-curve (curvature A*sin(2*pi*t/period)).

    speed in m/s, curvature in 1/m (the arc's curvature, the s-curve's amplitude), period in s.
    """

    kind: str = 'arc'
    speed: float = 3.0
    curvature: float = 0.05
    period_s: float = 8.0
    duration_s: float = 10.0

    def __post_init__(self) -> None:
        if self.kind not in DRIVE_KINDS:
            raise ValueError(f'unknown drive {self.kind!r} (one of {", ".join(DRIVE_KINDS)})')
        if not (self.duration_s > 0 and self.period_s > 0 and math.isfinite(self.speed)
                and math.isfinite(self.curvature)):
            raise ValueError(f'invalid drive parameters: {self}')

    def curvature_at(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.kind == 'straight':
            return np.zeros_like(t)
        if self.kind == 'arc':
            return np.full_like(t, self.curvature)
        return self.curvature * np.sin(2.0 * math.pi * t / self.period_s)

    def yaw_at(self, t: np.ndarray) -> np.ndarray:
        """Heading: the integral of speed * curvature, in closed form."""
        t = np.asarray(t, dtype=float)
        if self.kind == 'straight':
            return np.zeros_like(t)
        if self.kind == 'arc':
            return self.speed * self.curvature * t
        omega = 2.0 * math.pi / self.period_s
        return self.speed * self.curvature / omega * (1.0 - np.cos(omega * t))

    def sample(self, times: np.ndarray) -> DriveSamples:
        """The drive at `times` (seconds from its start, within [0, duration_s])."""
        times = np.asarray(times, dtype=float)
        grid = np.arange(0.0, self.duration_s + 2 * _GRID_DT, _GRID_DT)
        yaw = self.yaw_at(grid)
        vx, vy = self.speed * np.cos(yaw), self.speed * np.sin(yaw)
        steps = 0.5 * (grid[1:] - grid[:-1])
        x = np.concatenate([[0.0], np.cumsum(steps * (vx[1:] + vx[:-1]))])
        y = np.concatenate([[0.0], np.cumsum(steps * (vy[1:] + vy[:-1]))])
        kappa = self.curvature_at(times)
        return DriveSamples(
            t=times, x=np.interp(times, grid, x), y=np.interp(times, grid, y),
            yaw=self.yaw_at(times), speed=np.full_like(times, self.speed),
            yaw_rate=self.speed * kappa)
