"""Collision and decision geometry (plain numpy): does a planned path keep clear of an obstacle?

The vehicle is the footprint rectangle of the vehicle spec (core.vehicle: front, rear,
half-width, each plus the margin) on base_link, swept along the plan over the plan's whole
horizon. The plan's points are read back as the (speed, curvature) actions that drive them
(each step an arc from the last point and heading to the next point: exact for a plan the
kinematics integrated, a smooth path through the points of a fused one), and the rectangle is
put at every `step_s` along those arcs, heading with them. The obstacle is taken at the same
times, so a moving one is where it is when the vehicle is there. Past the plan's last point
the vehicle stays there. The clearance is the signed distance from the bare rectangle to the
footprint less the margin (< 0: collision); a box footprint is taken as points along its
outline every 5 cm (an error of at most 2.5 mm in the clearance for these sizes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offemma_planner.core.vehicle import VehicleSpec
from offemma_planner.scenario.model import Obstacle

OUTLINE_STEP_M = 0.05
REST_SPEED_MPS = 0.2    # a plan whose last step is slower than this has come to rest


@dataclass(frozen=True)
class Sweep:
    """The swept plan: sample stamps (s), base_link there (odometry frame) and its heading."""

    stamps: np.ndarray
    xy: np.ndarray
    heading: np.ndarray


def plan_actions(plan_xy: np.ndarray | Sequence[Sequence[float]],
                 plan_offsets: np.ndarray | Sequence[float]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) (speed, curvature) actions and their (n,) durations that drive the plan's points
    from the origin, heading 0: each step the arc from the last point, at the last heading,
    to the next point."""
    xy = np.asarray(plan_xy, dtype=float).reshape(-1, 2)
    offsets = np.asarray(plan_offsets, dtype=float).ravel()
    if len(xy) != len(offsets):
        raise ValueError(f'plan has {len(xy)} points and {len(offsets)} offsets')
    order = np.argsort(offsets, kind='stable')
    xy, offsets = xy[order], offsets[order]
    durations = np.diff(np.concatenate([[0.0], offsets]))
    actions = np.zeros((len(xy), 2))
    point, heading = np.zeros(2), 0.0
    for i, (target, dt) in enumerate(zip(xy, durations, strict=True)):
        chord = target - point
        length = float(np.hypot(*chord))
        if length < 1e-6 or dt <= 0:
            actions[i] = (0.0, 0.0)
            continue
        turn = 2.0 * math.remainder(math.atan2(chord[1], chord[0]) - heading, 2.0 * math.pi)
        arc = length / float(np.sinc(turn / (2.0 * math.pi)))   # chord = arc * sin(d/2)/(d/2)
        actions[i] = (arc / dt, turn / arc)
        point, heading = target, heading + turn
    return actions, durations


def sweep_actions(actions: np.ndarray, durations: np.ndarray, stamp: float, *,
                  pose: tuple[float, float, float], horizon_s: float, step_s: float) -> Sweep:
    """base_link along the actions' arcs every step_s from the stamp to the plan's end (at
    least horizon_s; it stays at the last point), odometry frame."""
    ends = np.cumsum(durations)
    end = max(float(ends[-1]) if len(ends) else 0.0, horizon_s)
    samples = np.arange(math.floor(end / step_s + 1e-9) + 1) * step_s
    x0, y0, yaw0 = pose
    xs, ys, hs = np.empty(len(samples)), np.empty(len(samples)), np.empty(len(samples))
    starts = ends - durations
    done = np.array([x0, y0, yaw0])   # the pose at the start of action `step`
    step = 0
    for k, t in enumerate(samples):
        while step < len(ends) and t > ends[step] + 1e-9:
            done = _arc(done, actions[step], float(durations[step]))
            step += 1
        here = done if step >= len(ends) else _arc(done, actions[step],
                                                   float(t - starts[step]))
        xs[k], ys[k], hs[k] = here
    return Sweep(stamps=stamp + samples, xy=np.stack([xs, ys], axis=1), heading=hs)


def _arc(state: np.ndarray, action: np.ndarray, dt: float) -> np.ndarray:
    """The pose after driving `action` (speed, curvature) for dt from `state` (x, y, yaw)."""
    arc = float(action[0]) * dt
    turn = float(action[1]) * arc
    heading = float(state[2])
    sin_over = float(np.sinc(turn / math.pi))
    one_minus = math.sin(turn / 2.0) * float(np.sinc(turn / (2.0 * math.pi)))
    c, s = math.cos(heading), math.sin(heading)
    return np.array([state[0] + arc * (c * sin_over - s * one_minus),
                     state[1] + arc * (s * sin_over + c * one_minus), heading + turn])


def sweep_plan(plan_xy: np.ndarray | Sequence[Sequence[float]],
               plan_offsets: np.ndarray | Sequence[float], stamp: float, *,
               pose: tuple[float, float, float], horizon_s: float, step_s: float) -> Sweep:
    """The plan (base frame at `stamp`) swept in the odometry frame (see the module doc)."""
    actions, durations = plan_actions(plan_xy, plan_offsets)
    return sweep_actions(actions, durations, stamp, pose=pose, horizon_s=horizon_s,
                         step_s=step_s)


def braking_sweep(speed: float, curvature: float, stamp: float, *,
                  pose: tuple[float, float, float], vehicle: VehicleSpec, horizon_s: float,
                  step_s: float) -> Sweep:
    """The hardest stop the vehicle can make: max_decel_mps2 from `speed` along the current
    arc (the distance rolled is the true v t - a t^2 / 2, not a plan's stepped speeds)."""
    samples = np.arange(math.floor(horizon_s / step_s + 1e-9) + 1) * step_s
    a = vehicle.max_decel_mps2
    v = max(0.0, speed)
    t = np.minimum(samples, v / a)
    rolled = v * t - 0.5 * a * t * t
    x0, y0, yaw0 = pose
    turn = curvature * rolled
    sin_over = np.sinc(turn / math.pi)
    one_minus = np.sin(turn / 2.0) * np.sinc(turn / (2.0 * math.pi))
    c, s = math.cos(yaw0), math.sin(yaw0)
    xy = np.stack([x0 + rolled * (c * sin_over - s * one_minus),
                   y0 + rolled * (s * sin_over + c * one_minus)], axis=1)
    return Sweep(stamps=stamp + samples, xy=xy, heading=yaw0 + turn)


def blind_sweep(speed: float, curvature: float, stamp: float, *,
                pose: tuple[float, float, float], steps: int, dt_s: float, step_s: float
                ) -> Sweep:
    """The blind continuation: the recorded speed and curvature held for `steps` actions
    (the kinematic backend's plan, which never looks at the image)."""
    actions = np.tile([speed, curvature], (steps, 1))
    return sweep_actions(actions, np.full(steps, dt_s), stamp, pose=pose,
                         horizon_s=steps * dt_s, step_s=step_s)


def footprint_points(obstacle: Obstacle, stamps: np.ndarray) -> tuple[np.ndarray, float]:
    """(len(stamps), k, 2) points of the footprint at each stamp and the radius around them:
    a disc is its centre and its radius, a box its outline every 5 cm and 0."""
    centres = obstacle.centre_at(stamps)
    if not obstacle.is_box:
        return centres[:, None, :], obstacle.radius
    hl, hd = obstacle.length / 2.0, obstacle.depth / 2.0
    n_l = max(2, math.ceil(obstacle.length / OUTLINE_STEP_M) + 1)
    n_d = max(2, math.ceil(obstacle.depth / OUTLINE_STEP_M) + 1)
    along, across = np.linspace(-hl, hl, n_l), np.linspace(-hd, hd, n_d)
    local = np.vstack([np.stack([along, np.full(n_l, hd)], 1),
                       np.stack([along, np.full(n_l, -hd)], 1),
                       np.stack([np.full(n_d, hl), across], 1),
                       np.stack([np.full(n_d, -hl), across], 1), [[0.0, 0.0]]])
    c, s = math.cos(obstacle.yaw), math.sin(obstacle.yaw)
    world = np.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], 1)
    return centres[:, None, :] + world[None, :, :], 0.0


def clearances(sweep: Sweep, obstacle: Obstacle, vehicle: VehicleSpec) -> np.ndarray:
    """(n,) clearance at each sample: signed distance from the bare rectangle to the footprint
    less the margin; +inf where the obstacle does not exist."""
    points, radius = footprint_points(obstacle, sweep.stamps)
    rel = points - sweep.xy[:, None, :]
    c, s = np.cos(sweep.heading)[:, None], np.sin(sweep.heading)[:, None]
    fwd = c * rel[..., 0] + s * rel[..., 1]
    left = -s * rel[..., 0] + c * rel[..., 1]
    centre_x = (vehicle.front_m - vehicle.rear_m) / 2.0
    half_x = (vehicle.front_m + vehicle.rear_m) / 2.0
    qx, qy = np.abs(fwd - centre_x) - half_x, np.abs(left) - vehicle.half_width_m
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    signed = outside + np.minimum(np.maximum(qx, qy), 0.0) - radius
    gap = signed.min(axis=1) - vehicle.margin_m
    if obstacle.is_box:   # the rectangle wholly inside a box footprint
        inside = obstacle.distance(sweep.xy, sweep.stamps) <= 0.0
        gap = np.where(inside, np.minimum(gap, -vehicle.margin_m), gap)
    return np.where(obstacle.present(sweep.stamps), gap, np.inf)


def clearance(sweep: Sweep, obstacle: Obstacle, vehicle: VehicleSpec) -> float:
    """The smallest clearance over the sweep (< 0: collision); +inf when the obstacle never
    exists during it."""
    gaps = clearances(sweep, obstacle, vehicle)
    return float(np.min(gaps)) if len(gaps) else math.inf


def collides(sweep: Sweep, obstacle: Obstacle, vehicle: VehicleSpec) -> bool:
    return clearance(sweep, obstacle, vehicle) < 0.0


def comes_to_rest(actions: np.ndarray) -> bool:
    """Whether a plan's last step is at rest (it stops; otherwise it keeps moving)."""
    return len(actions) == 0 or float(actions[-1, 0]) < REST_SPEED_MPS
