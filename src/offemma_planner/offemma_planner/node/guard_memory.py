"""planner_node's one traversability memory per run, and when its grid is due, ROS-free.

The plan guard's bird's-eye memory (guard/memory.py) is fed once a frame, on a worker, with
that frame's labels (None when none came: the grid still moves and fades), its camera and
the ego pose at its stamp in the odometry frame; the guard then judges the frame's plans
against memory.view(). A run is a timeline epoch (node/timeline.py): the first frame of a
newer epoch (time went back: a bag played again, a simulator reset) starts the memory
afresh, and a frame of an older epoch, or one older than the memory's newest frame (plans
of K frames in flight finish out of stamp order), is judged without it, by its own labels
alone, and leaves the memory as it is. The node resets it on deactivate; configure builds
a new one. With memory.enabled false in guard.yaml, or without the frame's pose, no frame
gets one.

The grid goes out as the OccupancyGrid of /offemma/guard/traversability after the update
that makes it due: at most one every `period_s` of the frames' stamps (sensor time, so a
replay faster than real time gets the same maps), 0 never. One lock covers the update, the
guard's reading of the view and the copy for the topic, since workers may share the
memory.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import numpy as np

from offemma_planner.core.camera import CameraModel
from offemma_planner.core.vehicle import VehicleSpec, load_vehicle_spec
from offemma_planner.guard.memory import MemoryView, OccupancyView, Pose2D, TraversabilityMemory
from offemma_planner.guard.plan_guard import LabelsError, PlanGuard
from offemma_planner.node.path_frame import EgoPose


class GuardMemory:
    """The node's TraversabilityMemory, its run and its grid's schedule; see the module doc."""

    def __init__(self, guard: PlanGuard, vehicle: VehicleSpec | None = None) -> None:
        self.vehicle = vehicle if vehicle is not None else \
            load_vehicle_spec(guard.config.vehicle_file)
        self.enabled = guard.config.memory.enabled
        self.memory = TraversabilityMemory(guard, self.vehicle)
        self._lock = threading.Lock()
        self._epoch: int | None = None
        self._newest: float | None = None
        self._published: float | None = None
        self._due: OccupancyView | None = None

    def reset(self) -> None:
        """Forget the ground and the tracks; the next frame starts a run."""
        with self._lock:
            self._forget()
            self._epoch = None

    def _forget(self) -> None:
        self.memory.reset()
        self._newest, self._published, self._due = None, None, None

    @contextlib.contextmanager
    def frame(self, epoch: int, stamp: float, pose: EgoPose | None,
              labels: np.ndarray | None, camera: CameraModel | None, *,
              period_s: float = 0.0) -> Iterator[MemoryView | None]:
        """Feed the frame of `epoch` at `stamp` in, and give the view its plans are judged
        against while the block runs (None: judge by the labels alone); the grid it made
        due is then take_due()'s."""
        with self._lock:
            yield self._update(epoch, stamp, pose, labels, camera, period_s=period_s)

    def _update(self, epoch: int, stamp: float, pose: EgoPose | None,
                labels: np.ndarray | None, camera: CameraModel | None, *,
                period_s: float) -> MemoryView | None:
        if not self.enabled or pose is None:
            return None
        if self._epoch is None or epoch > self._epoch:
            self._forget()
            self._epoch = epoch
        elif epoch < self._epoch or (self._newest is not None and stamp < self._newest):
            return None
        where = Pose2D(pose.x, pose.y, pose.yaw)
        try:
            update = self.memory.update(labels, camera, where, stamp)
        except LabelsError:   # the guard reports the image; the grid still moves on
            update = self.memory.update(None, camera, where, stamp)
        if update.refused is not None and self.memory.stamp != stamp:
            return None   # a pose or stamp that is not finite: nothing to judge against
        self._newest = stamp
        if period_s > 0 and (self._published is None or stamp - self._published >= period_s):
            self._published = stamp
            self._due = self.memory.to_occupancy()
        return self.memory.view()

    def take_due(self) -> OccupancyView | None:
        """The grid a frame made due (once), else None."""
        with self._lock:
            due, self._due = self._due, None
            return due

    def occupancy(self) -> OccupancyView | None:
        """The grid now; None before the run's first update."""
        with self._lock:
            return None if self.memory.stamp is None else self.memory.to_occupancy()
