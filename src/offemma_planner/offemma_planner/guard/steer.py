"""The plans the guard may publish instead of an unsafe one: the feasible stop and a small fan
of (speed, curvature) alternatives around the fused plan, all within the vehicle spec.

A plan here is what the kinematic model integrates: one (speed m/s, curvature 1/m) action a
step. The fused path comes as points; its actions are read back from them (chord length over
dt, heading change over length). The fan keeps the fused plan's mean speed (times each
steer.speed_factors) and bends its mean curvature by each steer.curvature_offsets; speeds
move from the vehicle's speed now by at most the acceleration or deceleration limit a step,
and curvature is clipped to the curvature and lateral-acceleration limits at each speed, so
every alternative passes core.vehicle.feasibility_problem. The stop is
core.vehicle.stop_actions: the hardest braking the vehicle allows, not an instant halt.
Plain numpy, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.core.vehicle import VehicleSpec, feasibility_problem, stop_actions
from offemma_planner.guard.config import SteerConfig


@dataclass(frozen=True)
class Alternative:
    """A plan the guard can publish in place of the model's: its path, actions and origin."""

    trajectory: np.ndarray
    actions: tuple[tuple[float, float], ...]
    source: str


def actions_of(trajectory: np.ndarray, dt_s: float) -> list[tuple[float, float]]:
    """(speed, curvature) of each step of an (n, 2) path from the origin, heading 0."""
    xy = np.asarray(trajectory, dtype=float).reshape(-1, 2)
    path = np.vstack([np.zeros((1, 2)), xy])
    seg = np.diff(path, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    out: list[tuple[float, float]] = []
    heading = 0.0
    for (dx, dy), arc in zip(seg.tolist(), length.tolist(), strict=True):
        if arc < 1e-6:
            out.append((0.0, 0.0))
            continue
        chord = math.atan2(dy, dx)
        # an arc's chord points half way through its turn
        turn = 2.0 * math.remainder(chord - heading, 2.0 * math.pi)
        out.append((arc / dt_s, turn / arc))
        heading += turn
    return out


def speed_now_of(trajectory: np.ndarray | None, dt_s: float) -> float:
    """The speed a path starts with: its first step's length over dt (0 without a path)."""
    if trajectory is None or len(trajectory) == 0:
        return 0.0
    x, y = np.asarray(trajectory, dtype=float)[0]
    speed = math.hypot(float(x), float(y)) / dt_s
    return speed if math.isfinite(speed) else 0.0


def feasible_stop(speed_now_mps: float, curvature: float, steps: int, dt_s: float,
                  vehicle: VehicleSpec) -> Alternative:
    """Braking at the vehicle's limit from speed_now_mps, on the current curvature."""
    actions = stop_actions(speed_now_mps, curvature, steps, dt_s, vehicle)
    return Alternative(integrate_actions(actions, dt_s), tuple(actions),
                       f'stop from {max(0.0, speed_now_mps):.1f} m/s at '
                       f'{vehicle.max_decel_mps2:g} m/s^2')


def fan(trajectory: np.ndarray, dt_s: float, speed_now_mps: float, vehicle: VehicleSpec,
        config: SteerConfig) -> list[Alternative]:
    """The feasible (speed, curvature) alternatives around a path, nearest curvature first."""
    actions = actions_of(trajectory, dt_s)
    if not actions:
        return []
    speeds = np.array([a[0] for a in actions])
    curvatures = np.array([a[1] for a in actions])
    mean_speed = float(speeds.mean())
    total = float(speeds.sum())
    mean_curvature = float((curvatures * speeds).sum() / total) if total > 1e-9 else 0.0
    if mean_speed < 0.1:
        return []
    out = []
    offsets = sorted(config.curvature_offsets, key=abs)
    for factor in config.speed_factors:
        target = min(mean_speed * factor, vehicle.max_speed_mps)
        for offset in offsets:
            plan = _ramp(target, mean_curvature + offset, len(actions), dt_s,
                         speed_now=speed_now_mps, vehicle=vehicle)
            if feasibility_problem(plan, dt_s, speed_now_mps, vehicle) is None:
                out.append(Alternative(integrate_actions(plan, dt_s), tuple(plan),
                                       f'fan: {target:.1f} m/s, curvature '
                                       f'{mean_curvature + offset:+.2f} 1/m'))
    return out


def _ramp(speed: float, curvature: float, steps: int, dt_s: float, *, speed_now: float,
          vehicle: VehicleSpec) -> list[tuple[float, float]]:
    """Actions that reach `speed` within the acceleration limits and hold `curvature`,
    clipped to what the vehicle can turn at each speed."""
    out = []
    current = max(0.0, speed_now)
    for _ in range(steps):
        step_up, step_down = vehicle.max_accel_mps2 * dt_s, vehicle.max_decel_mps2 * dt_s
        current = min(current + step_up, speed) if speed >= current \
            else max(current - step_down, speed)
        bound = vehicle.max_curvature_per_m
        if current > 1e-9:
            bound = min(bound, vehicle.max_lateral_accel_mps2 / (current * current))
        out.append((current, max(-bound, min(bound, curvature))))
    return out


def path_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between two paths' points, step by step (the shorter one's length)."""
    n = min(len(a), len(b))
    if n == 0:
        return math.inf
    diff = np.asarray(a, dtype=float)[:n] - np.asarray(b, dtype=float)[:n]
    return float(np.hypot(diff[:, 0], diff[:, 1]).mean())


__all__ = ['Alternative', 'actions_of', 'fan', 'feasible_stop', 'path_gap', 'speed_now_of']
