"""Obstacle regions tracked in the memory: connected regions, velocity from the centroids, a
plan checked against where a moving obstacle will be, and the worst-case speed of a region
seen once."""

from __future__ import annotations

import numpy as np
import pytest
from guard_plans import GRASS, OBSTACLE, SKY

from offemma_msgs_py.legend import load_legend
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.core.kinematics import integrate_actions
from offemma_planner.guard.config import GuardConfig
from offemma_planner.guard.memory import Pose2D, TraversabilityMemory
from offemma_planner.guard.plan_guard import PlanGuard, Verdict
from offemma_planner.guard.tracking import ObstacleTracker, connected_regions


def test_connected_regions_join_diagonal_neighbours_only() -> None:
    mask = np.zeros((6, 8), dtype=bool)
    mask[0, 0] = mask[1, 1] = mask[2, 2] = True      # one diagonal chain
    mask[4:6, 5:8] = True                            # a block
    mask[0, 6] = True                                # alone
    regions = sorted(connected_regions(mask), key=len)
    assert [len(r) for r in regions] == [1, 3, 6]
    assert {tuple(c) for c in regions[1].tolist()} == {(0, 0), (1, 1), (2, 2)}
    assert connected_regions(np.zeros((3, 3), dtype=bool)) == []


def test_a_track_learns_the_velocity_of_a_moving_region() -> None:
    config = GuardConfig().tracking
    tracker = ObstacleTracker(config)
    cells = np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2], [0.2, 0.2]])
    for k in range(6):
        stamp = 0.2 * k
        tracker.update([cells + np.array([10.0, 3.0 - 1.2 * stamp]),
                        cells + np.array([20.0, 0.0])], stamp)
    assert len(tracker.tracks) == 2
    mover = min(tracker.tracks, key=lambda t: t.centroid[0])
    assert mover.tracked(config) and mover.hits == 6
    assert mover.velocity == pytest.approx((0.0, -1.2), abs=1e-6)
    standing = max(tracker.tracks, key=lambda t: t.centroid[0])
    assert standing.speed_mps == pytest.approx(0.0, abs=1e-9)
    assert [t.id for t in tracker.movers()] == [mover.id]     # the static one is the memory's


@pytest.fixture(scope='module')
def setup() -> tuple[PlanGuard, CameraModel, tuple]:
    camera = CameraModel.rellis(480, 300)
    return PlanGuard(GuardConfig(), load_legend()), camera, ground_under_pixels(camera)


def frame(ground: tuple, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    x, y, on_ground = ground
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    labels[on_ground & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)] = OBSTACLE
    return labels


def test_a_crossing_obstacle_is_met_where_it_will_be(setup: tuple) -> None:
    guard, camera, ground = setup
    memory = TraversabilityMemory(guard)
    pose = Pose2D(0.0, 0.0, 0.0)
    # 10 Hz, standing still: a 0.6 m obstacle 9 m ahead crossing from the left at 1 m/s
    for k in range(8):
        stamp = 0.1 * k
        y = 3.0 - 1.0 * stamp
        labels = frame(ground, 9.0, 9.6, y - 0.3, y + 0.3)
        memory.update(labels, camera, pose, stamp)
    path = integrate_actions([(2.0, 0.0)] * 5, 1.0)
    assert guard.check(labels, camera, path).verdict is Verdict.OK   # not on the path now
    judged = guard.check(labels, camera, path, memory=memory.view())
    assert judged.verdict is Verdict.UNSAFE, judged.reason
    assert 'obstacle track' in judged.reason and 'm/s' in judged.reason
    # it reaches y = 0 after about 2.3 s more; the vehicle's front is at 9 m at about 4 s
    assert 2.0 <= judged.first_unsafe_t_s <= 4.5
    assert 'moving_obstacle' in judged.steps[judged.first_unsafe_step - 1].classes
    # a path that stops short of its track is clear
    short = integrate_actions([(1.0, 0.0)] * 3 + [(0.0, 0.0)] * 2, 1.0)
    clear = guard.check(labels, camera, short, memory=memory.view())
    assert clear.verdict is not Verdict.UNSAFE and 'track' not in clear.reason


def test_a_region_seen_once_may_move_at_the_worst_case_speed(setup: tuple) -> None:
    guard, camera, ground = setup
    memory = TraversabilityMemory(guard)
    pose = Pose2D(0.0, 0.0, 0.0)
    beside = frame(ground, 8.0, 8.6, 2.4, 3.0)          # 2.4 m left of the path, standing
    memory.update(beside, camera, pose, 0.0)
    path = integrate_actions([(2.0, 0.0)] * 5, 1.0)
    once = guard.check(beside, camera, path, memory=memory.view())
    assert once.verdict is Verdict.UNSAFE and 'seen once' in once.reason
    # grown at 1.5 m/s it meets the footprint before the front gets level with it (3.5 s)
    assert once.first_unsafe_t_s < (8.0 - 0.96) / 2.0
    memory.update(beside, camera, pose, 1.0)            # seen twice: a velocity from two
    twice = guard.check(beside, camera, path, memory=memory.view())   # positions is no fit
    assert twice.verdict is Verdict.UNSAFE and 'up to 1.5 m/s' in twice.reason, twice.reason
    memory.update(beside, camera, pose, 2.0)            # three times, two seconds: standing
    again = guard.check(beside, camera, path, memory=memory.view())
    assert again.verdict is not Verdict.UNSAFE, again.reason    # (step 1 is not remembered)
    assert 'not_remembered' in again.reason
