"""GuardMemory, planner_node's one traversability memory per run, without ROS: each frame feeds
it at its pose, its plans are judged against it (an obstacle below the view is still
unsafe), a newer epoch starts it afresh, older frames leave it alone, its grid is due once
a period of stamps; and the OccupancyGrid built from it."""

from __future__ import annotations

import math
import threading
from dataclasses import replace

import numpy as np
import pytest
from guard_plans import GRASS, OBSTACLE, SKY, plan_of

from offemma_msgs_py import numpy_to_image, rclpy_types
from offemma_msgs_py.legend import load_legend
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.guard.config import MemoryConfig
from offemma_planner.guard.plan_guard import PlanGuard, Verdict, load_guard_config
from offemma_planner.node.frame_guard import FramePlace, NodeGuard
from offemma_planner.node.guard_memory import GuardMemory
from offemma_planner.node.outputs import occupancy_grid
from offemma_planner.node.path_frame import EgoPose
from offemma_planner.planning.planner_config import PlannerConfig

WIDTH, HEIGHT = 480, 300
BLOCK_X = (20.0, 21.0)    # an obstacle across the path, fixed in odometry


@pytest.fixture
def guard() -> PlanGuard:
    return PlanGuard(load_guard_config(), load_legend())


@pytest.fixture
def camera(guard: PlanGuard) -> CameraModel:
    return guard.camera_for(np.zeros((HEIGHT, WIDTH), np.uint8))


def seen_from(camera: CameraModel, x: float) -> np.ndarray:
    """The labels the camera sees from odometry (x, 0), heading +x: grass under sky, the
    block where it is in view."""
    bx, by, on_ground = ground_under_pixels(camera)
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    ox = bx + x
    labels[on_ground & (ox >= BLOCK_X[0]) & (ox <= BLOCK_X[1]) & (np.abs(by) <= 1.5)] = OBSTACLE
    return labels


def test_the_memory_judges_an_obstacle_below_the_view_unsafe(guard: PlanGuard,
                                                             camera: CameraModel) -> None:
    node_guard = NodeGuard(guard, threading.Condition(), capacity=4)
    cfg = PlannerConfig(method='cot-sc', samples=1, guard_mode='report')
    plan = plan_of([[(2.0, 0.0)] * 5])
    verdicts = []
    for i, x in enumerate((12.0, 14.0, 16.0, 18.0)):     # 2 m/s: 8 m, then 2 m ahead
        stamp = 100.0 + i
        with node_guard.cond:
            node_guard.on_labels(stamp, labels_msg(seen_from(camera, x)))
        guarded = node_guard.apply(stamp, plan, cfg, 0.0, lambda: False,
                                   at=FramePlace(0, EgoPose(x, 0.0, 0.0), 2.0))
        verdicts.append(guarded)
    last = verdicts[-1]
    assert not (seen_from(camera, 18.0) == OBSTACLE).any()   # below this frame's view
    assert last.verdict is Verdict.UNSAFE and last.speed_now_mps == 2.0
    # the same frame without the memory: the block is below the view and left out
    alone = node_guard.apply(103.0, plan, cfg, 0.0, lambda: False)
    assert alone.verdict is not Verdict.UNSAFE


def test_a_frame_feeds_the_memory_at_its_pose_and_the_grid_is_due_once_a_period(
        guard: PlanGuard, camera: CameraModel) -> None:
    memory = GuardMemory(guard)
    assert memory.occupancy() is None and memory.take_due() is None
    with memory.frame(0, 10.0, EgoPose(12.0, 0.0, 0.0), seen_from(camera, 12.0), camera,
                      period_s=1.0) as view:
        assert view is not None and view.stamp == 10.0
    grid = memory.take_due()
    assert grid is not None and memory.take_due() is None
    assert grid.resolution_m == guard.config.memory.resolution_m
    assert {0, 100, -1} <= set(np.unique(grid.data).tolist())
    # the vehicle is in the middle of the grid, the block's cells unsafe
    centre = grid.origin_x + grid.width * grid.resolution_m / 2
    assert centre == pytest.approx(12.0, abs=grid.resolution_m)
    column = int((BLOCK_X[0] + 0.5 - grid.origin_x) / grid.resolution_m)
    row = int((0.0 - grid.origin_y) / grid.resolution_m)
    assert grid.data[row, column] == 100
    for stamp, due in ((10.5, False), (11.0, True), (11.2, False)):
        with memory.frame(0, stamp, EgoPose(12.0, 0.0, 0.0), None, None, period_s=1.0):
            pass
        assert (memory.take_due() is not None) is due, stamp


def test_older_frames_leave_the_memory_and_a_newer_epoch_starts_it_afresh(
        guard: PlanGuard, camera: CameraModel) -> None:
    memory = GuardMemory(guard)
    here = EgoPose(12.0, 0.0, 0.0)
    with memory.frame(1, 10.0, here, seen_from(camera, 12.0), camera) as view:
        assert view is not None
    for epoch, stamp in ((1, 9.0), (0, 20.0)):   # out of stamp order; a run before
        with memory.frame(epoch, stamp, here, None, None) as view:
            assert view is None
        assert memory.memory.stamp == 10.0
    with memory.frame(2, 1.0, here, None, None) as view:   # time went back: a new run
        assert view is not None
    assert (memory.occupancy().data == -1).all()   # type: ignore[union-attr]
    memory.reset()
    assert memory.occupancy() is None


def test_no_memory_without_a_pose_or_when_guard_yaml_turns_it_off(guard: PlanGuard,
                                                                  camera: CameraModel) -> None:
    memory = GuardMemory(guard)
    with memory.frame(0, 1.0, None, seen_from(camera, 0.0), camera) as view:
        assert view is None
    off = PlanGuard(replace(guard.config, memory=MemoryConfig(enabled=False)), guard.legend)
    memory = GuardMemory(off)
    with memory.frame(0, 1.0, EgoPose(0.0, 0.0, 0.0), seen_from(camera, 0.0), camera,
                      period_s=1.0) as view:
        assert view is None
    assert memory.take_due() is None


def test_a_labels_image_of_the_wrong_size_still_moves_the_grid(guard: PlanGuard) -> None:
    memory = GuardMemory(guard)
    with memory.frame(0, 5.0, EgoPose(3.0, 4.0, 0.5), np.zeros((7, 9), np.uint8),
                      None) as view:
        assert view is not None and view.pose.x == 3.0
    assert memory.memory.stamp == 5.0


def test_the_occupancy_grid_message(guard: PlanGuard, camera: CameraModel) -> None:
    memory = GuardMemory(guard)
    with memory.frame(0, 10.25, EgoPose(12.0, -3.0, math.pi / 2), seen_from(camera, 0.0),
                      camera):
        pass
    view = memory.occupancy()
    assert view is not None
    msg = occupancy_grid(rclpy_types(), view, 'odom')
    assert msg.header.frame_id == 'odom'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (10, 250_000_000)
    assert msg.info.map_load_time == msg.header.stamp
    assert msg.info.resolution == pytest.approx(view.resolution_m)
    assert (msg.info.width, msg.info.height) == (view.width, view.height)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == pytest.approx(
        (view.origin_x, view.origin_y))
    assert msg.info.origin.orientation.w == 1.0
    np.testing.assert_array_equal(np.asarray(msg.data, dtype=np.int8), view.data.ravel())


def labels_msg(labels: np.ndarray) -> object:
    types = rclpy_types()
    return numpy_to_image(types, labels, 'mono8', types.Header())
