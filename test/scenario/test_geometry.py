"""Collision geometry against hand-computed cases: straight, arc, box, moving, stopping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offemma_planner.scenario.geometry import clearance, collides, sweep_plan
from offemma_planner.scenario.model import Obstacle

CLEAR = 1.0      # half-width 0.75 + margin 0.25
HORIZON, STEP = 3.0, 0.05


def straight(speed: float = 3.0, steps: int = 5) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.arange(1, steps + 1, dtype=float)
    return np.stack([speed * offsets, np.zeros(steps)], axis=1), offsets


def sweep(xy: np.ndarray, offsets: np.ndarray, pose: tuple[float, float, float] = (0, 0, 0),
          stamp: float = 0.0):
    return sweep_plan(xy, offsets, stamp, pose=pose, horizon_s=HORIZON, step_s=STEP)


def disc(x: float, y: float, r: float = 0.5, **kw: float) -> Obstacle:
    return Obstacle(kind='rock', x=x, y=y, t_ref=kw.pop('t_ref', 0.0), height=1.0, radius=r,
                    **kw)


def test_straight_plan_hits_a_disc_on_its_line_and_passes_one_beside_it():
    xy, t = straight()
    assert collides(sweep(xy, t), disc(6.0, 0.0), CLEAR)
    # 2 m to the side: 2 - 0.5 (radius) - 1.0 (clearance) = 0.5 m to spare
    assert clearance(sweep(xy, t), disc(6.0, 2.0), CLEAR) == pytest.approx(0.5, abs=1e-9)
    # 1.4 m to the side: 1.4 - 0.5 - 1.0 = -0.1, a graze is a collision
    assert clearance(sweep(xy, t), disc(6.0, -1.4), CLEAR) == pytest.approx(-0.1, abs=1e-9)


def test_obstacle_beyond_the_horizon_is_not_reached():
    xy, t = straight()                    # 9 m in the 3 s horizon
    assert clearance(sweep(xy, t), disc(11.0, 0.0), CLEAR) == pytest.approx(
        11.0 - 9.0 - 0.5 - CLEAR, abs=1e-9)


def test_arc_plan_in_a_rotated_ego_frame():
    radius, speed = 20.0, 3.0
    offsets = np.arange(1, 51) * 0.1      # finely stepped, so the chords follow the arc
    angle = speed * offsets / radius
    xy = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle))], axis=1)
    pose = (5.0, -2.0, math.pi / 3)       # the frame's ego pose in odom
    on_arc = angle[19]                    # where the plan is at 2 s
    local = np.array([radius * math.sin(on_arc), radius * (1 - math.cos(on_arc))])
    c, s = math.cos(pose[2]), math.sin(pose[2])
    world = np.array([pose[0] + c * local[0] - s * local[1], pose[1] + s * local[0]
                      + c * local[1]])
    assert collides(sweep(xy, offsets, pose), disc(*world), CLEAR)
    # 3 m nearer the arc's centre at the same angle: 3 - 0.5 - 1.0 = 1.5 m to spare
    centre_local = np.array([0.0, radius])
    inward = (centre_local - local) / np.linalg.norm(centre_local - local)
    inner = local + 3.0 * inward
    inner_world = (pose[0] + c * inner[0] - s * inner[1], pose[1] + s * inner[0] + c * inner[1])
    assert clearance(sweep(xy, offsets, pose), disc(*inner_world), CLEAR) == pytest.approx(
        1.5, abs=1e-3)


def test_box_footprint_across_the_path():
    xy, t = straight()
    # 2 m long across the path, 0.3 m deep, centre 1.5 m to the left: its near end is 0.5 m
    # from the path, inside the 1.0 m clearance
    barrier = Obstacle(kind='barrier', x=6.0, y=1.5, t_ref=0.0, height=1.0, length=2.0,
                       depth=0.3, yaw=math.pi / 2)
    assert clearance(sweep(xy, t), barrier, CLEAR) == pytest.approx(-0.5, abs=1e-9)
    far = Obstacle(kind='barrier', x=6.0, y=3.5, t_ref=0.0, height=1.0, length=2.0,
                   depth=0.3, yaw=math.pi / 2)
    assert clearance(sweep(xy, t), far, CLEAR) == pytest.approx(1.5, abs=1e-9)


def test_moving_obstacle_crossing_when_the_vehicle_is_there_collides():
    xy, t = straight()                    # the vehicle is at x = 6 at t = 2 s
    crossing = disc(6.0, 0.0, vy=1.5, t_ref=2.0)
    assert collides(sweep(xy, t), crossing, CLEAR)


def test_moving_obstacle_crossing_before_or_after_the_vehicle_passes():
    xy, t = straight()
    # crossed y = 0 two seconds before the frame: d^2 = (3t - 6)^2 + (1.5t + 3)^2, least at
    # t = 1.2 s: sqrt(28.8) = 5.367 m between centres
    before = disc(6.0, 0.0, vy=1.5, t_ref=-2.0)
    assert clearance(sweep(xy, t), before, CLEAR) == pytest.approx(
        math.sqrt(28.8) - 0.5 - CLEAR, abs=1e-9)
    # crosses 3 s after the vehicle: d^2 = (3t - 6)^2 + (1.5t - 7.5)^2, least at t = 2.6 s:
    # sqrt(16.2) = 4.025 m
    after = disc(6.0, 0.0, vy=1.5, t_ref=5.0)
    assert clearance(sweep(xy, t), after, CLEAR) == pytest.approx(
        math.sqrt(16.2) - 0.5 - CLEAR, abs=1e-9)


def test_a_plan_that_stops_short_avoids_it():
    offsets = np.arange(1, 6, dtype=float)
    xy = np.array([[3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 0.0]])
    assert clearance(sweep(xy, offsets), disc(6.0, 0.0), CLEAR) == pytest.approx(
        3.0 - 0.5 - CLEAR, abs=1e-9)


def test_an_obstacle_that_appears_after_the_horizon_is_never_met():
    xy, t = straight()
    late = disc(6.0, 0.0, onset=4.0)
    assert clearance(sweep(xy, t), late, CLEAR) == math.inf
    early = disc(6.0, 0.0, onset=1.0)
    assert collides(sweep(xy, t), early, CLEAR)


def test_plan_points_and_offsets_must_agree():
    with pytest.raises(ValueError, match='offsets'):
        sweep_plan([[1.0, 0.0]], [1.0, 2.0], 0.0, pose=(0, 0, 0), horizon_s=3, step_s=0.1)
