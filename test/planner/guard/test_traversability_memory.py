"""The guard's bird's-eye memory: ground seen earlier still counts when it is below the view
or outside it, ground never seen stays unseen, the grid moves and turns with the odometry,
cells fade, and the occupancy view says 0 / 100 / -1 in the odometry frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from guard_plans import GRASS, OBSTACLE, SKY

from offemma_msgs_py.legend import Legend, load_legend
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.guard.config import GuardConfig, MemoryConfig, TrackingConfig
from offemma_planner.guard.memory import Pose2D, TraversabilityMemory
from offemma_planner.guard.plan_guard import NOT_REMEMBERED, PlanGuard, Verdict

STATIC = GuardConfig(tracking=TrackingConfig(enabled=False))


@pytest.fixture(scope='module')
def legend() -> Legend:
    return load_legend()


@pytest.fixture(scope='module')
def camera() -> CameraModel:
    return CameraModel.rellis(480, 300)


@pytest.fixture(scope='module')
def ground(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return ground_under_pixels(camera)


def scene(ground: tuple, pose: Pose2D, *blocks: tuple[float, float, float, float]
          ) -> np.ndarray:
    """Grass under sky with obstacle rectangles (x0, x1, y0, y1) fixed in odometry, seen
    from the vehicle at pose."""
    bx, by, on_ground = ground
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    ox, oy = pose.x + c * bx - s * by, pose.y + s * bx + c * by
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    for x0, x1, y0, y1 in blocks:
        labels[on_ground & (ox >= x0) & (ox <= x1) & (oy >= y0) & (oy <= y1)] = OBSTACLE
    return labels


def straight(speed: float) -> np.ndarray:
    return integrate_actions([(speed, 0.0)] * 5, 1.0)


def test_an_obstacle_below_the_view_is_remembered_and_stops_the_plan(
        legend: Legend, camera: CameraModel, ground: tuple) -> None:
    guard = PlanGuard(STATIC, legend)
    memory = TraversabilityMemory(guard)
    block = (7.0, 8.0, -1.0, 1.0)
    for x in np.arange(0.0, 4.51, 0.5):      # drive up to it: from 7 m to 2.5 m ahead
        pose = Pose2D(float(x), 0.0, 0.0)
        memory.update(scene(ground, pose, block), camera, pose, float(x))
    labels = scene(ground, pose, block)
    assert not (labels == OBSTACLE).any()        # this frame no longer sees it
    path = straight(1.5)
    assert guard.check(labels, camera, path).verdict is Verdict.OK
    judged = guard.check(labels, camera, path, memory=memory.view())
    assert judged.verdict is Verdict.UNSAFE and 'obstacle' in judged.reason
    assert judged.first_unsafe_distance_m == pytest.approx(2.5 - 0.96, abs=0.4)


def test_ground_never_seen_below_the_view_stays_unseen(legend: Legend, camera: CameraModel,
                                                       ground: tuple) -> None:
    guard = PlanGuard(STATIC, legend)
    memory = TraversabilityMemory(guard)
    pose = Pose2D(0.0, 0.0, 0.0)
    labels = scene(ground, pose)
    memory.update(labels, camera, pose, 0.0)
    slow = integrate_actions([(0.6, 0.0)] * 5, 1.0)     # 3 m: all below the view
    assert guard.check(labels, camera, slow).verdict is Verdict.OK
    judged = guard.check(labels, camera, slow, memory=memory.view())
    assert judged.verdict is Verdict.UNSEEN
    assert any('not_remembered' in s.classes for s in judged.steps)
    # once the vehicle has driven up, that ground is remembered free
    for x in (1.5, 3.0, 4.5):
        memory.update(scene(ground, Pose2D(-x, 0.0, 0.0)), camera, Pose2D(-x, 0.0, 0.0), 0.0)
    memory.update(labels, camera, pose, 0.1)
    assert guard.check(labels, camera, slow, memory=memory.view()).verdict is Verdict.OK


def test_the_grid_turns_and_moves_with_the_odometry(legend: Legend, camera: CameraModel,
                                                    ground: tuple) -> None:
    guard = PlanGuard(STATIC, legend)
    memory = TraversabilityMemory(guard)
    start = Pose2D(10.0, -5.0, 0.3)
    block_centre = (10.0 + 8.0 * math.cos(0.3), -5.0 + 8.0 * math.sin(0.3))
    cx, cy = block_centre
    memory.update(scene(ground, start, (cx - 0.5, cx + 0.5, cy - 0.5, cy + 0.5)), camera,
                  start, 0.0)
    # turned a quarter left, the block 2 m to the vehicle's right: out of this frame's view
    moved = Pose2D(cx - 2.0 * math.cos(0.3), cy - 2.0 * math.sin(0.3), 0.3 + math.pi / 2)
    memory.update(scene(ground, moved), camera, moved, 1.0)
    view = memory.view()
    c, s = math.cos(moved.yaw), math.sin(moved.yaw)
    dx, dy = cx - moved.x, cy - moved.y
    in_base = np.array([[c * dx + s * dy, -s * dx + c * dy]])
    np.testing.assert_allclose(in_base, [[0.0, -2.0]], atol=1e-9)
    assert view.codes_at(in_base)[0] == OBSTACLE
    assert view.codes_at(in_base + np.array([0.0, 2.0]))[0] != OBSTACLE


def test_cells_fade_and_free_frames_clear_an_unsafe_cell(legend: Legend, camera: CameraModel,
                                                         ground: tuple) -> None:
    config = GuardConfig(tracking=TrackingConfig(enabled=False),
                         memory=MemoryConfig(fade_s=2.0, confidence_cap=2))
    memory = TraversabilityMemory(PlanGuard(config, legend))
    pose = Pose2D(0.0, 0.0, 0.0)
    block = (8.0, 9.0, -0.5, 0.5)
    point = np.array([[8.5, 0.0]])
    for stamp in (0.0, 0.1, 0.2):
        memory.update(scene(ground, pose, block), camera, pose, stamp)
    assert memory.view().codes_at(point)[0] == OBSTACLE
    memory.update(scene(ground, pose), camera, pose, 0.3)    # cap 2: one free frame ...
    assert memory.view().codes_at(point)[0] == OBSTACLE
    memory.update(scene(ground, pose), camera, pose, 0.4)    # ... and a second clear it
    assert memory.view().codes_at(point)[0] == GRASS
    memory.update(None, None, pose, 2.3)                     # no labels: ages only
    assert memory.view().codes_at(point)[0] == GRASS
    memory.update(None, None, pose, 2.5)
    assert memory.view().codes_at(point)[0] == NOT_REMEMBERED
    assert (memory.to_occupancy().data == -1).all()


def test_the_occupancy_view_is_int8_in_odometry_with_its_origin(
        legend: Legend, camera: CameraModel, ground: tuple) -> None:
    memory = TraversabilityMemory(PlanGuard(STATIC, legend))
    pose = Pose2D(3.1, -2.0, 0.0)
    memory.update(scene(ground, pose, (11.0, 12.0, -2.5, -1.5)), camera, pose, 5.0)
    grid = memory.to_occupancy()
    assert grid.data.dtype == np.int8 and grid.data.shape == (200, 200)
    assert (grid.width, grid.height, grid.resolution_m, grid.stamp) == (200, 200, 0.2, 5.0)
    assert set(np.unique(grid.data).tolist()) == {-1, 0, 100}
    # the vehicle is in the middle; the obstacle cells are where the block is, in odometry
    assert grid.origin_x == pytest.approx(3.0 - 20.0) and grid.origin_y == pytest.approx(-22.0)
    rows, cols = np.nonzero(grid.data == 100)
    xs = grid.origin_x + (cols + 0.5) * grid.resolution_m
    ys = grid.origin_y + (rows + 0.5) * grid.resolution_m
    assert xs.min() >= 10.8 and xs.max() <= 12.2 and ys.min() >= -2.7 and ys.max() <= -1.3
    # behind the vehicle nothing was seen
    assert (grid.data[:, :100] == -1).all()


def test_a_time_jump_back_or_a_bad_camera_is_not_added(legend: Legend, camera: CameraModel,
                                                       ground: tuple) -> None:
    memory = TraversabilityMemory(PlanGuard(STATIC, legend))
    pose = Pose2D(0.0, 0.0, 0.0)
    memory.update(scene(ground, pose, (8.0, 9.0, -0.5, 0.5)), camera, pose, 10.0)
    assert (memory.to_occupancy().data == 100).any()
    memory.update(scene(ground, pose), camera, pose, 5.0)     # time went back: reset
    assert not (memory.to_occupancy().data == 100).any()
    broken = CameraModel(width=480, height=300, fx=0.0, fy=0.0, cx=240.0, cy=150.0)
    update = memory.update(scene(ground, pose, (8.0, 9.0, -0.5, 0.5)), broken, pose, 6.0)
    assert update.refused is not None and 'fx' in update.refused
    assert not (memory.to_occupancy().data == 100).any()


def test_a_thin_pole_between_the_footprint_samples_is_under_the_footprint(
        legend: Legend, camera: CameraModel, ground: tuple) -> None:
    """Terrain the guard does not track (a pole is non-traversable, like a tree) is checked
    on the whole rectangle: the samples across the footprint are 0.3 m apart, and a pole of
    0.2 m between two of them would pass the samples of the image alone."""
    non_traversable = legend.by_name('non_traversable').id
    guard = PlanGuard(STATIC, legend)
    memory = TraversabilityMemory(guard)
    pole = (6.0, 6.2, 0.05, 0.25)            # between the samples at 0 and 0.3 m across
    pose = Pose2D(0.0, 0.0, 0.0)
    labels = scene(ground, pose, pole)
    labels[labels == OBSTACLE] = non_traversable
    assert (labels == non_traversable).any()
    memory.update(labels, camera, pose, 0.0)
    path = straight(2.0)
    assert guard.check(labels, camera, path).verdict is not Verdict.UNSAFE   # the gap
    judged = guard.check(labels, camera, path, memory=memory.view())
    assert judged.verdict is Verdict.UNSAFE and 'non_traversable' in judged.reason
    clear = integrate_actions([(2.0, 0.15)] * 5, 1.0)   # bends left: 1.2 m aside at 4 m
    assert guard.check(labels, camera, clear, memory=memory.view()).verdict \
        is not Verdict.UNSAFE
