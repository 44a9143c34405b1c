"""Collision and decision geometry (plain numpy): does a planned path keep clear of an obstacle?

The vehicle is a disc of radius half-width + margin centred on base_link, swept along the
plan: the plan (base frame at the frame's stamp, positions at time offsets) is put into the
odometry frame with the ego pose at that stamp and sampled every `step_s` seconds from 0 to
the horizon, linear between the plan's points; the obstacle is taken at the same times, so a
moving one is where it is when the vehicle is there. The plan collides when, at some sample,
the distance from the vehicle's centre to the obstacle's footprint is below the clearance.
A plan that stops short of the obstacle therefore avoids it. Past the plan's last point the
vehicle is taken to stay there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offemma_planner.scenario.model import Case, Obstacle


@dataclass(frozen=True)
class Sweep:
    """The swept plan: sample stamps (s) and the vehicle's centre there (odometry frame)."""

    stamps: np.ndarray
    xy: np.ndarray


def sweep_plan(plan_xy: np.ndarray | Sequence[Sequence[float]],
               plan_offsets: np.ndarray | Sequence[float], stamp: float, *,
               pose: tuple[float, float, float], horizon_s: float, step_s: float) -> Sweep:
    """The plan sampled at stamp + 0, step, ..., horizon, in the odometry frame."""
    xy = np.asarray(plan_xy, dtype=float).reshape(-1, 2)
    offsets = np.asarray(plan_offsets, dtype=float).ravel()
    if len(xy) != len(offsets):
        raise ValueError(f'plan has {len(xy)} points and {len(offsets)} offsets')
    t = np.concatenate([[0.0], offsets])
    pts = np.vstack([np.zeros((1, 2)), xy])
    order = np.argsort(t, kind='stable')
    t, pts = t[order], pts[order]
    n = math.floor(horizon_s / step_s + 1e-9) + 1
    samples = np.minimum(np.arange(n) * step_s, horizon_s)
    local = np.stack([np.interp(samples, t, pts[:, 0]), np.interp(samples, t, pts[:, 1])],
                     axis=1)
    x0, y0, yaw0 = pose
    c, s = math.cos(yaw0), math.sin(yaw0)
    world = np.stack([x0 + c * local[:, 0] - s * local[:, 1],
                      y0 + s * local[:, 0] + c * local[:, 1]], axis=1)
    return Sweep(stamps=stamp + samples, xy=world)


def clearance(sweep: Sweep, obstacle: Obstacle, clearance_m: float) -> float:
    """The smallest distance between the swept disc's edge and the footprint (< 0: collision);
    infinite when the obstacle never exists during the sweep."""
    gaps = obstacle.distance(sweep.xy, sweep.stamps)
    return float(np.min(gaps)) - clearance_m if len(gaps) else math.inf


def collides(sweep: Sweep, obstacle: Obstacle, clearance_m: float) -> bool:
    return clearance(sweep, obstacle, clearance_m) < 0.0


def decides(scene_type: str, anchor_stamp: float, onset: float | None, stamp: float,
            horizon_s: float) -> bool:
    """Whether a frame stamped `stamp` must avoid the obstacle (docs/scenarios.md):
    static and dynamic, when the recorded drive reaches the anchor within the horizon;
    sudden, every frame from the obstacle's onset."""
    if scene_type == 'sudden':
        return onset is not None and stamp >= onset - 1e-6
    return stamp < anchor_stamp <= stamp + horizon_s + 1e-6


def is_decision_frame(case: Case, stamp: float, horizon_s: float) -> bool:
    return decides(case.scene_type, case.anchor_stamp, case.obstacle.onset, stamp, horizon_s)
