"""A standing obstacle seen from a moving vehicle keeps one track that stands (issue 26), and
a pole grazing the footprint's edge is caught where the scorer's rectangle touches it.

The scenario draws an obstacle as an upright billboard: the bottom edge on its ground
contact, the top `height` above it. Read as flat ground, its pixels make a streak from the
contact out along the viewing ray to the range; the streak's far part moves with the
vehicle, and so did the region's centroid, so a standing pole used to get a speed of 1-3 m/s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from guard_plans import GRASS, OBSTACLE, SKY

from offemma_msgs_py.legend import load_legend
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.guard.config import GuardConfig
from offemma_planner.guard.memory import Pose2D, TraversabilityMemory
from offemma_planner.guard.plan_guard import PlanGuard, Verdict
from offemma_planner.guard.tracking import ObstacleTracker


@pytest.fixture(scope='module')
def setup() -> tuple[PlanGuard, CameraModel, tuple]:
    camera = CameraModel.rellis(960, 600)
    return PlanGuard(GuardConfig(), load_legend()), camera, ground_under_pixels(camera)


def upright(ground: tuple, camera: CameraModel, pose: Pose2D, at: tuple[float, float],
            width: float = 0.3, height: float = 2.0) -> np.ndarray:
    """Labels of a frame from `pose` with a billboard `width` wide and `height` tall standing
    on `at` (odometry), drawn as the scenario's sprites are."""
    _, _, on_ground = ground
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx, dy = at[0] - pose.x, at[1] - pose.y
    bx, by = c * dx + s * dy, -s * dx + c * dy
    ray = np.array([bx - camera.mount_x, by - camera.mount_y])
    side = np.array([-ray[1], ray[0]]) / float(np.hypot(*ray)) * width / 2.0
    corners = np.array([[bx + side[0], by + side[1], 0.0], [bx - side[0], by - side[1], 0.0],
                        [bx, by, 0.0], [bx, by, height]])
    uv, _ = camera.project(corners)
    u0, u1 = sorted((float(uv[0, 0]), float(uv[1, 0])))
    v0, v1 = float(uv[3, 1]), float(uv[2, 1])
    rows = slice(max(0, math.floor(v0 + 0.5)), max(0, math.floor(v1 + 0.5)))
    cols = slice(max(0, math.floor(u0 + 0.5)), max(0, math.floor(u1 + 0.5)))
    labels[rows, cols] = OBSTACLE
    return labels


@pytest.mark.parametrize(('rate_hz', 'frames'), [(10.0, 8), (1.0, 3)])
def test_a_standing_pole_seen_from_a_moving_vehicle_keeps_one_standing_track(
        setup: tuple, rate_hz: float, frames: int) -> None:
    guard, camera, ground = setup
    memory = TraversabilityMemory(guard)
    pole = (12.0, 0.4)
    for k in range(frames):
        stamp = k / rate_hz
        pose = Pose2D(3.0 * stamp, 0.0, 0.0)          # driving at it at 3 m/s
        memory.update(upright(ground, camera, pose, pole), camera, pose, stamp)
        assert len(memory.tracker.tracks) == 1, [t.to_record(guard.config.tracking)
                                                 for t in memory.tracker.tracks]
    track, = memory.tracker.tracks
    config = guard.config.tracking
    assert track.hits == frames and track.tracked(config)
    assert track.speed_mps < config.static_speed_mps, track.to_record(config)
    # its position is where it stands, not the streak's middle
    assert math.hypot(track.centroid[0] - pole[0], track.centroid[1] - pole[1]) < 0.3
    assert track not in memory.tracker.movers()


def test_a_region_cut_by_the_edge_of_the_view_gives_no_position(setup: tuple) -> None:
    guard, camera, ground = setup
    memory = TraversabilityMemory(guard)
    pole = (9.0, 0.0)
    # 1 Hz at 3 m/s: 9 m, 6 m, then 3 m ahead, below the view's bottom edge (about 3.7 m)
    for k in range(3):
        pose = Pose2D(3.0 * k, 0.0, 0.0)
        memory.update(upright(ground, camera, pose, pole), camera, pose, float(k))
    track, = memory.tracker.tracks
    assert track.hits == 2                  # the cut sighting kept it alive, without a fix
    assert track.speed_mps < guard.config.tracking.static_speed_mps, \
        track.to_record(guard.config.tracking)


def test_association_of_a_crossing_mover_at_one_hertz() -> None:
    config = GuardConfig().tracking
    tracker = ObstacleTracker(config)
    cells = np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2], [0.2, 0.2]])
    for k in range(4):                      # 1.5 m a frame, the walker of the 1 Hz suite
        tracker.update([cells + np.array([10.0, 3.0 - 1.5 * k])], float(k))
    track, = tracker.tracks
    assert track.tracked(config) and track.velocity == pytest.approx((0.0, -1.5), abs=1e-6)


def paint_disc(ground: tuple, pose: Pose2D, centre: tuple[float, float],
               radius: float) -> np.ndarray:
    x, y, on_ground = ground
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    ox, oy = pose.x + x, pose.y + y                   # yaw 0
    labels[on_ground & (np.hypot(ox - centre[0], oy - centre[1]) <= radius)] = OBSTACLE
    return labels


def test_a_pole_grazing_the_footprint_edge_is_caught(setup: tuple) -> None:
    guard, camera, ground = setup
    memory = TraversabilityMemory(guard)
    # a 0.24 m pole (the scenario's thinnest) whose edge is 0.88 m from the path: inside the
    # scorer's rectangle (0.7 m half-width and the 0.2 m margin), and in a 0.2 m cell that no
    # sample of the footprint (0.25 m along, 0.3 m across) lands in
    centre, radius = (9.9, 1.0), 0.12
    for k in range(6):
        stamp = 0.1 * k
        pose = Pose2D(0.3 * k, 0.0, 0.0)
        labels = paint_disc(ground, pose, centre, radius)
        memory.update(labels, camera, pose, stamp)
    half = guard.config.half_width_m + guard.config.margin_m
    assert centre[1] - radius < half                  # the scorer's rectangle touches it
    path = integrate_actions([(3.0, 0.0)] * 5, 1.0)
    judged = guard.check(labels, camera, path, memory=memory.view())
    assert judged.verdict is Verdict.UNSAFE, judged.reason
    # a path 0.3 m further right keeps clear of it
    aside = path - np.array([0.0, 0.3])
    clear = guard.check(labels, camera, aside, memory=memory.view())
    assert clear.verdict is not Verdict.UNSAFE, clear.reason
