"""What planner_node keeps for the plan guard, without ROS: labels by stamp, the newest
camera_info, the traversability memory, the tally, and the frame's guarded plan.

planner_node feeds the messages in from its callbacks and asks for a frame's guarded plan on
a worker; this class pairs the frame with the labels of its own stamp, picks the camera
(camera_info intrinsics when their size matches the labels, else the RELLIS camera scaled
to them), feeds the frame into the memory (guard_memory.GuardMemory) and applies guard.mode
against the labels and the memory. The lock is the node's: every method expects it held,
except apply(), which takes it only while it waits for the labels and picks the camera.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from offemma_msgs_py import image_to_numpy
from offemma_msgs_py.diagnostics import OK
from offemma_planner.core.camera import CameraModel
from offemma_planner.guard.plan_guard import GuardMode, PlanGuard
from offemma_planner.node.guard_memory import GuardMemory
from offemma_planner.node.labels_buffer import LabelsBuffer
from offemma_planner.node.path_frame import EgoPose
from offemma_planner.planning.guarded_plan import GuardedPlan, GuardTally, guard_plan
from offemma_planner.planning.planner import PlanResult
from offemma_planner.planning.planner_config import PlannerConfig


def labels_of(msg: Any) -> np.ndarray:
    """The label ids of a segment node's labels image; ValueError unless it is mono8."""
    if str(msg.encoding) not in ('mono8', '8UC1'):
        raise ValueError(f'labels image encoding {msg.encoding!r}, expected mono8')
    return image_to_numpy(msg)


@dataclass(frozen=True)
class FramePlace:
    """Where a frame was taken: its timeline epoch, the ego pose at its stamp (odometry
    frame; None without odometry), the speed then (m/s) and the curvature driven (1/m;
    None: the plan's own), which the feasible stop starts from."""

    epoch: int
    pose: EgoPose | None
    speed_now_mps: float | None = None
    curvature_now_per_m: float | None = None


class NodeGuard:
    """The plan guard's inputs and counts for one node; see the module docstring."""

    def __init__(self, guard: PlanGuard, cond: threading.Condition, capacity: int) -> None:
        self.guard = guard
        self.cond = cond
        self.labels = LabelsBuffer(cond, capacity=capacity)
        self.tally = GuardTally()
        self.memory = GuardMemory(guard)
        self.camera_info: Any | None = None
        self.labels_received: float | None = None

    def on_labels(self, stamp: float, msg: Any) -> None:
        self.labels_received = time.monotonic()
        self.labels.put(stamp, msg)

    def camera(self, labels: np.ndarray) -> CameraModel:
        """The camera the labels were seen with."""
        camera = self.guard.camera_for(labels)
        info = self.camera_info
        if info is not None and (int(info.width), int(info.height)) == \
                (camera.width, camera.height):
            camera = camera.with_intrinsics(list(info.k), camera.width, camera.height)
        return camera

    def apply(self, stamp: float, result: PlanResult, cfg: PlannerConfig, wait_s: float,
              stopping: Callable[[], bool], *, at: FramePlace | None = None,
              grid_period_s: float = 0.0) -> GuardedPlan:
        """guard.mode applied to a frame's plan, with the labels of its stamp (waiting up to
        wait_s for them; without them, and without a memory, every verdict is unseen) and,
        given where the frame was taken, the memory fed with them (its grid due every
        grid_period_s, GuardMemory.frame). Call without the lock."""
        if cfg.guard_mode == GuardMode.OFF.value:
            return guard_plan(result, self.guard, GuardMode.OFF, labels=None, camera=None,
                              config=cfg)
        with self.cond:
            msg = self.labels.wait_for(stamp, wait_s, stopping)
        labels, error, camera = None, None, None
        if msg is not None:
            try:
                labels = labels_of(msg)
            except ValueError as exc:
                error = str(exc)
        if labels is not None:
            with self.cond:
                camera = self.camera(labels)
        memory = (self.memory.frame(at.epoch, stamp, at.pose, labels, camera,
                                    period_s=grid_period_s)
                  if at is not None else contextlib.nullcontext(None))
        with memory as view:
            return guard_plan(result, self.guard, cfg.guard_mode, labels=labels,
                              camera=camera, config=cfg, labels_error=error, memory=view,
                              vehicle=self.memory.vehicle,
                              speed_now_mps=at.speed_now_mps if at is not None else None,
                              curvature_now_per_m=(at.curvature_now_per_m if at is not None
                                                   else None))

    def status(self, name: str, mode: str, labels_topic: str) -> dict[str, Any]:
        """The plan guard's /diagnostics status: the tally's level, message and counts."""
        if mode == GuardMode.OFF.value:
            level, message, values = OK, 'off', self.tally.status()[2]
        else:
            level, message, values = self.tally.status()
        age = None if self.labels_received is None else time.monotonic() - self.labels_received
        return {'name': name, 'level': level, 'message': message, 'hardware_id': 'guard',
                'values': {'mode': mode, **values, 'labels_topic': labels_topic,
                           'labels_age_s': '' if age is None else f'{age:.1f}'}}
