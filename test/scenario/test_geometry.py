"""Collision geometry against hand-computed cases: the vehicle spec's rectangle (front and rear
0.76 m, half-width 0.7 m, margin 0.2 m) swept along straight, arc, stopping and moving cases
over the plan's whole horizon; the plan read back as actions; the braking and blind sweeps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.core.vehicle import VehicleSpec
from offemma_planner.scenario.geometry import (
    blind_sweep,
    braking_sweep,
    clearance,
    collides,
    comes_to_rest,
    plan_actions,
    sweep_plan,
)
from offemma_planner.scenario.model import Obstacle

CAR = VehicleSpec()
HORIZON, STEP = 5.0, 0.05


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
    assert collides(sweep(xy, t), disc(6.0, 0.0), CAR)
    # 2 m to the side: 2 - 0.5 (radius) - 0.7 (half-width) - 0.2 (margin) = 0.6 m to spare
    assert clearance(sweep(xy, t), disc(6.0, 2.0), CAR) == pytest.approx(0.6, abs=1e-9)
    # 1.3 m to the side: 1.3 - 0.5 - 0.9 = -0.1, a graze is a collision
    assert clearance(sweep(xy, t), disc(6.0, -1.3), CAR) == pytest.approx(-0.1, abs=1e-9)


def test_the_whole_plan_is_swept_not_only_three_seconds():
    xy, t = straight()                    # 15 m in 5 s; 9 m by 3 s
    assert collides(sweep(xy, t), disc(12.0, 0.0), CAR)
    # beyond the plan's end (15 m): 20 - 15 - 0.5 - 0.76 (front) - 0.2 = 3.54 m
    assert clearance(sweep(xy, t), disc(20.0, 0.0), CAR) == pytest.approx(3.54, abs=1e-9)


def test_plan_read_back_as_the_actions_that_drive_it():
    actions = [(3.0, 0.05), (3.0, 0.1), (2.0, -0.2), (1.0, 0.0), (0.0, 0.0)]
    xy = integrate_actions(actions, 1.0)
    back, durations = plan_actions(xy, np.arange(1.0, 6.0))
    assert np.allclose(back, actions, atol=1e-9) and np.allclose(durations, 1.0)
    assert comes_to_rest(back) and not comes_to_rest(back[:3])


def test_arc_plan_in_a_rotated_ego_frame_heads_along_the_arc():
    radius, speed = 20.0, 3.0
    xy = integrate_actions([(speed, 1.0 / radius)] * 5, 1.0)
    pose = (5.0, -2.0, math.pi / 3)       # the frame's ego pose in odom
    s = sweep(xy, np.arange(1.0, 6.0), pose)
    angle = speed * 2.0 / radius          # where the plan is at 2 s
    k = round(2.0 / STEP)
    assert s.heading[k] == pytest.approx(pose[2] + angle, abs=1e-9)
    local = np.array([radius * math.sin(angle), radius * (1 - math.cos(angle))])
    c, sn = math.cos(pose[2]), math.sin(pose[2])
    world = (pose[0] + c * local[0] - sn * local[1], pose[1] + sn * local[0] + c * local[1])
    assert np.allclose(s.xy[k], world, atol=1e-9)
    assert collides(s, disc(*world), CAR)
    # 3 m nearer the arc's centre at the same angle: 3 - 0.5 - 0.9 = 1.6 m to spare
    inward = (np.array([0.0, radius]) - local) / np.linalg.norm([0.0, radius] - local)
    inner = local + 3.0 * inward
    inner_world = (pose[0] + c * inner[0] - sn * inner[1], pose[1] + sn * inner[0]
                   + c * inner[1])
    assert clearance(s, disc(*inner_world), CAR) == pytest.approx(1.6, abs=2e-3)


def test_box_footprint_across_the_path():
    xy, t = straight()
    # 2 m long across the path, 0.3 m deep, centre 1.5 m to the left: its near end is 0.5 m
    # from the path, 0.2 m inside the half-width, so -0.2 - 0.2 (margin)
    barrier = Obstacle(kind='barrier', x=6.0, y=1.5, t_ref=0.0, height=1.0, length=2.0,
                       depth=0.3, yaw=math.pi / 2)
    assert clearance(sweep(xy, t), barrier, CAR) == pytest.approx(-0.4, abs=1e-9)
    far = Obstacle(kind='barrier', x=6.0, y=3.5, t_ref=0.0, height=1.0, length=2.0,
                   depth=0.3, yaw=math.pi / 2)
    assert clearance(sweep(xy, t), far, CAR) == pytest.approx(2.5 - 0.9, abs=1e-9)


def test_moving_obstacle_crossing_when_the_vehicle_is_there_collides():
    xy, t = straight()                    # the vehicle is at x = 6 at t = 2 s
    assert collides(sweep(xy, t), disc(6.0, 0.0, vy=1.5, t_ref=2.0), CAR)
    # crossed y = 0 three seconds before: at t = 2 s it is 4.5 m aside and leaving
    assert not collides(sweep(xy, t), disc(6.0, 0.0, vy=1.5, t_ref=-1.0), CAR)


def test_a_plan_that_stops_short_avoids_it():
    offsets = np.arange(1, 6, dtype=float)
    xy = np.array([[3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 0.0]])
    # the front bumper (0.76 + 0.2 margin) 6 - 3 - 0.5 - 0.96 = 1.54 m short of it
    assert clearance(sweep(xy, offsets), disc(6.0, 0.0), CAR) == pytest.approx(1.54, abs=1e-9)


def test_braking_rolls_the_true_stopping_distance():
    s = braking_sweep(3.0, 0.0, 0.0, pose=(0.0, 0.0, 0.0), vehicle=CAR, horizon_s=5.0,
                      step_s=0.05)
    assert s.xy[-1, 0] == pytest.approx(CAR.stopping_distance_m(3.0)) == pytest.approx(1.8)
    assert s.xy[20, 0] == pytest.approx(3.0 - 1.25)          # v t - a t^2 / 2 at 1 s
    # an obstacle edge 1.8 + 0.96 + 0.1 m ahead is stopped for, 0.1 m nearer it is not
    assert clearance(s, disc(1.8 + 0.96 + 0.1 + 0.5, 0.0), CAR) == pytest.approx(0.1)
    assert collides(s, disc(1.8 + 0.96 - 0.1 + 0.5, 0.0), CAR)


def test_blind_continuation_holds_speed_and_curvature():
    s = blind_sweep(2.0, 0.0, 10.0, pose=(1.0, 1.0, 0.0), steps=5, dt_s=1.0, step_s=0.05)
    assert s.stamps[-1] == pytest.approx(15.0) and s.xy[-1] == pytest.approx([11.0, 1.0])


def test_an_obstacle_that_appears_after_the_plan_is_never_met():
    xy, t = straight()
    assert clearance(sweep(xy, t), disc(6.0, 0.0, onset=5.5), CAR) == math.inf
    assert collides(sweep(xy, t), disc(6.0, 0.0, onset=1.0), CAR)


def test_plan_points_and_offsets_must_agree():
    with pytest.raises(ValueError, match='offsets'):
        sweep_plan([[1.0, 0.0]], [1.0, 2.0], 0.0, pose=(0, 0, 0), horizon_s=3, step_s=0.1)
