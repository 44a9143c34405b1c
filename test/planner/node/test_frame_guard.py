"""NodeGuard, planner_node's plan-guard bookkeeping without ROS: a frame is judged on the labels
of its own stamp or on none, camera_info is used only when its size matches the labels, and
the /diagnostics status follows guard.mode."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest
from guard_plans import GRASS, OBSTACLE, SKY, plan_of

from offemma_msgs_py import numpy_to_image, rclpy_types
from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_msgs_py.legend import load_legend
from offemma_planner.core.camera import ground_under_pixels
from offemma_planner.guard.plan_guard import PlanGuard, Verdict, load_guard_config
from offemma_planner.node.frame_guard import NodeGuard, labels_of
from offemma_planner.planning.planner_config import PlannerConfig

WIDTH, HEIGHT = 480, 300
TYPES = rclpy_types()


@pytest.fixture
def node_guard() -> NodeGuard:
    guard = PlanGuard(load_guard_config(), load_legend())
    return NodeGuard(guard, threading.Condition(), capacity=4)


def labels_msg(node_guard: NodeGuard, block: bool) -> object:
    """A mono8 labels image of grass under sky, with an obstacle 7-9 m ahead when block."""
    camera = node_guard.guard.camera_for(np.zeros((HEIGHT, WIDTH), np.uint8))
    x, y, on_ground = ground_under_pixels(camera)
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    if block:
        labels[on_ground & (x >= 7.0) & (x <= 9.0) & (np.abs(y) <= 1.5)] = OBSTACLE
    return numpy_to_image(TYPES, labels, 'mono8', TYPES.Header())


def config(mode: str) -> PlannerConfig:
    return PlannerConfig(method='cot-sc', samples=1, guard_mode=mode)


def straight() -> object:
    return plan_of([[(2.0, 0.0)] * 5])


def test_the_labels_of_the_frames_stamp_judge_it_and_no_other(node_guard: NodeGuard) -> None:
    with node_guard.cond:
        node_guard.on_labels(1.0, labels_msg(node_guard, block=True))
        node_guard.on_labels(2.0, labels_msg(node_guard, block=False))
    unsafe = node_guard.apply(1.0, straight(), config('stop'), 0.0, lambda: False)
    assert unsafe.verdict is Verdict.UNSAFE and unsafe.stopped
    clear = node_guard.apply(2.0, straight(), config('stop'), 0.0, lambda: False)
    assert clear.verdict is Verdict.OK and not clear.stopped
    missing = node_guard.apply(3.0, straight(), config('stop'), 0.05, lambda: False)
    assert missing.verdict is Verdict.UNSEEN and missing.labels_state == 'missing'
    for guarded in (unsafe, clear, missing):
        node_guard.tally.add(guarded)
    status = node_guard.status('guard', 'stop', '/labels')
    assert status['level'] == WARN  # the last frame had no labels
    assert status['values']['frames_unsafe'] == 1 and status['values']['labels_missing'] == 1
    assert status['values']['labels_topic'] == '/labels' and status['values']['labels_age_s']


def test_off_checks_nothing_and_says_off(node_guard: NodeGuard) -> None:
    guarded = node_guard.apply(1.0, straight(), config('off'), 5.0, lambda: False)
    assert guarded.verdict is None and not guarded.stopped
    status = node_guard.status('guard', 'off', '/labels')
    assert (status['level'], status['message']) == (OK, 'off')
    assert status['values']['labels_age_s'] == ''


def test_a_stop_plan_is_an_error_status(node_guard: NodeGuard) -> None:
    with node_guard.cond:
        node_guard.on_labels(1.0, labels_msg(node_guard, block=True))
    node_guard.tally.add(node_guard.apply(1.0, straight(), config('stop'), 0.0, lambda: False))
    assert node_guard.status('guard', 'stop', '/labels')['level'] == ERROR


def test_camera_info_is_used_only_when_its_size_matches_the_labels(
        node_guard: NodeGuard) -> None:
    labels = np.zeros((HEIGHT, WIDTH), np.uint8)
    scaled = node_guard.camera(labels)
    k = [500.0, 0.0, 240.0, 0.0, 500.0, 150.0, 0.0, 0.0, 1.0]
    node_guard.camera_info = SimpleNamespace(width=WIDTH, height=HEIGHT, k=k)
    assert node_guard.camera(labels).fx == 500.0
    node_guard.camera_info = SimpleNamespace(width=1920, height=1200, k=k)
    assert node_guard.camera(labels) == scaled


def test_labels_of_refuses_what_is_not_mono8(node_guard: NodeGuard) -> None:
    rgb = numpy_to_image(TYPES, np.zeros((4, 4, 3), np.uint8), 'rgb8', TYPES.Header())
    with pytest.raises(ValueError, match='expected mono8'):
        labels_of(rgb)
