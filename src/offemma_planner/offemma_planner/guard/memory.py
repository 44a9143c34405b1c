"""The guard's bird's-eye memory: what the labels said about the ground, kept as the vehicle
drives on, in the odometry frame.

One frame sees the ground from 3.7 m (the image's bottom edge, RELLIS mount) to the range,
inside the camera's 37 degrees. An obstacle the vehicle drives up to leaves the view below,
and one it turns towards was outside it. The memory is a square grid of `memory.size_m` at
`memory.resolution_m`, centred on the vehicle and moved with it by the odometry pose (x, y,
yaw). Each frame, a fixed lattice of ground points (two a cell, in the base frame,
those that land in the image within max_range_m) reads its label through the camera model
(flat ground, z = 0), is put into odometry by the pose and votes in its cell: unsafe
samples (guard.unsafe_labels) make the cell unsafe at once; a frame that sees it only free
takes one from its confidence (up to memory.confidence_cap), so a cell seen unsafe three
times needs three free frames to clear. Unseen labels (sky, unknown) leave a cell as it was.
A cell not seen for memory.fade_s is forgotten. Each cell keeps its unsafe and free label,
when it was last seen, and that confidence.

The guard asks the memory (MemoryView.codes_at) about the footprint samples the frame does
not see; ground never seen stays unseen. The obstacle-class cells seen in each frame feed
the tracker (guard/tracking.py). to_occupancy() is the nav_msgs/OccupancyGrid view.
No heights: anything is flat paint on the ground. Plain numpy, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from offemma_planner.core.camera import CameraModel
from offemma_planner.core.vehicle import VehicleSpec
from offemma_planner.guard.plan_guard import (
    NOT_REMEMBERED,
    MovingConflict,
    PlanGuard,
    camera_problem,
    check_labels,
)
from offemma_planner.guard.tracking import Footprint, ObstacleTracker, regions_of

_IGNORE, _FREE, _UNSAFE, _TRACKED = 0, 1, 2, 3


@dataclass(frozen=True)
class Pose2D:
    """The vehicle's pose in the odometry frame: metres and radians (yaw about z)."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class OccupancyView:
    """The memory as a nav_msgs/OccupancyGrid's content: data (height, width) int8, row
    major with x along a row (0 free, 100 unsafe, -1 unknown); origin is the odometry
    position of cell [0, 0]'s outer corner, the grid axis-aligned with odometry."""

    data: np.ndarray
    resolution_m: float
    origin_x: float
    origin_y: float
    stamp: float

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])


@dataclass(frozen=True)
class MemoryUpdate:
    """What one update did: cells seen this frame (free, unsafe), tracks, or why not."""

    cells_free: int = 0
    cells_unsafe: int = 0
    tracks: int = 0
    refused: str | None = None

    def to_record(self) -> dict[str, Any]:
        return {'cells_free': self.cells_free, 'cells_unsafe': self.cells_unsafe,
                'tracks': self.tracks, 'refused': self.refused}


class TraversabilityMemory:
    """The rolling grid and its obstacle tracker; see the module docstring."""

    def __init__(self, guard: PlanGuard, vehicle: VehicleSpec | None = None) -> None:
        self.guard = guard
        self.config = guard.config.memory
        cfg = guard.config
        vehicle = vehicle or VehicleSpec()
        self.footprint = Footprint(front_m=cfg.front_m + cfg.margin_m,
                                   rear_m=vehicle.rear_m + cfg.margin_m,
                                   half_width_m=cfg.half_width_m + cfg.margin_m)
        self.tracker = ObstacleTracker(cfg.tracking, cell_m=self.config.resolution_m)
        self.cells = max(2, round(self.config.size_m / self.config.resolution_m))
        # Per label id: ignore (unseen labels), free, unsafe, or unsafe and tracked.
        kinds = np.full(256, _IGNORE, dtype=np.uint8)
        for label in guard.legend.labels:
            if label.name in cfg.unsafe_labels:
                kinds[label.id] = _TRACKED if label.name in cfg.tracking.labels else _UNSAFE
            elif label.name not in cfg.unseen_labels:
                kinds[label.id] = _FREE
        self._kinds = kinds
        self._lattice_of: tuple[CameraModel, np.ndarray, np.ndarray] | None = None
        self.pose: Pose2D | None = None
        self.stamp: float | None = None
        self.reset()

    def reset(self) -> None:
        """Forget everything (a time jump back, a new drive)."""
        n = self.cells
        self.origin = (0, 0)                          # odometry cell index of [0, 0]
        self.seen_s = np.full((n, n), -np.inf)
        self.confidence = np.zeros((n, n), dtype=np.int16)   # > 0 unsafe, <= 0 free
        self.unsafe_label = np.zeros((n, n), dtype=np.uint8)
        self.free_label = np.zeros((n, n), dtype=np.uint8)
        self.tracker.reset()
        self.pose, self.stamp = None, None

    def update(self, labels: np.ndarray | None, camera: CameraModel | None, pose: Pose2D,
               stamp: float) -> MemoryUpdate:
        """Move the grid to `pose` (odometry, at `stamp`), forget faded cells and, with
        labels, add what this frame sees and update the tracks. A time that goes back
        resets the memory. Raises LabelsError for a labels image of the wrong shape."""
        if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw, stamp)):
            return MemoryUpdate(refused=f'pose or stamp not finite: {pose}, {stamp}')
        if self.stamp is not None and stamp < self.stamp - 1e-6:
            self.reset()
        self._recentre(pose)
        self.pose, self.stamp = pose, stamp
        faded = np.flatnonzero((self.seen_s < stamp - self.config.fade_s)
                               & (self.seen_s > -np.inf))
        self.seen_s.reshape(-1)[faded] = -np.inf
        self.confidence.reshape(-1)[faded] = 0
        if labels is None:
            return MemoryUpdate(tracks=len(self.tracker.tracks))
        if camera is not None and (problem := camera_problem(camera)) is not None:
            return MemoryUpdate(tracks=len(self.tracker.tracks),
                                refused=f'camera refused: {problem}')
        labels = check_labels(labels, camera)
        camera = camera if camera is not None else self.guard.camera_for(labels)
        return self._add(labels, camera, pose, stamp)

    def _add(self, labels: np.ndarray, camera: CameraModel, pose: Pose2D,
             stamp: float) -> MemoryUpdate:
        """Vote the lattice's samples into their cells: a bincount over (cell, kind), then
        work on the touched cells only (whole-grid array work would cost more than the
        rest of the update)."""
        points, pixels = self._lattice(camera)
        ids = labels.ravel()[pixels]
        kinds = self._kinds[ids]
        cell = self._cell_index(points, pose)
        size = self.cells * self.cells
        voting = (cell >= 0) & (kinds != _IGNORE)
        key = np.where(voting, cell * 4 + kinds, size * 4)
        counts = np.bincount(key, minlength=size * 4 + 1)[:size * 4].reshape(size, 4)
        touched = np.flatnonzero(np.bincount(cell[voting], minlength=size))
        mine = counts[touched]
        need = self.config.min_unsafe_samples
        now_unsafe = mine[:, _UNSAFE] + mine[:, _TRACKED] >= need
        now_free = (mine[:, _FREE] > 0) & ~now_unsafe
        confidence = self.confidence.reshape(-1)
        old = confidence[touched]
        cap = self.config.confidence_cap
        confidence[touched] = np.where(now_unsafe, np.minimum(np.maximum(old, 0) + 1, cap),
                                       np.where(now_free, np.maximum(old - 1, -cap), old))
        self.seen_s.reshape(-1)[touched[now_unsafe | now_free]] = stamp
        unsafe = (kinds >= _UNSAFE) & (cell >= 0)
        free = (kinds == _FREE) & (cell >= 0)
        self.unsafe_label.reshape(-1)[cell[unsafe]] = ids[unsafe]
        self.free_label.reshape(-1)[cell[free]] = ids[free]
        if self.guard.config.tracking.enabled:
            moving = touched[mine[:, _TRACKED] >= need]
            res, n = self.config.resolution_m, self.cells
            groups = regions_of(moving // n, moving % n, (n, n))
            regions = [np.column_stack([(rc[:, 1] + self.origin[0] + 0.5) * res,
                                        (rc[:, 0] + self.origin[1] + 0.5) * res])
                       for rc in groups]
            c, s = math.cos(pose.yaw), math.sin(pose.yaw)
            viewpoint = (pose.x + c * camera.mount_x - s * camera.mount_y,
                         pose.y + s * camera.mount_x + c * camera.mount_y)
            edges = [_at_edge(centres, camera=camera, pose=pose, cell_m=res)
                     for centres in regions]
            self.tracker.update(regions, stamp, viewpoint=viewpoint, edges=edges)
        return MemoryUpdate(cells_free=int(now_free.sum()), cells_unsafe=int(now_unsafe.sum()),
                            tracks=len(self.tracker.tracks))

    def _lattice(self, camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame ground points (two a cell) that this camera sees within range,
        and the flat pixel index each reads (computed once per camera)."""
        if self._lattice_of is not None and self._lattice_of[0] == camera:
            return self._lattice_of[1], self._lattice_of[2]
        reach = min(self.guard.config.max_range_m,
                    self.config.size_m / 2 * math.sqrt(2.0))
        spacing = self.config.resolution_m / math.sqrt(2.0)     # two samples a cell
        xs = np.arange(spacing / 2, reach, spacing)
        ys = np.arange(-reach, reach, spacing) + spacing / 2
        gx, gy = np.meshgrid(xs, ys)
        flat = np.column_stack([gx.ravel(), gy.ravel()])
        flat = flat[np.hypot(flat[:, 0], flat[:, 1]) <= reach]
        uv, in_front = camera.project(np.column_stack([flat, np.zeros(len(flat))]))
        col, row = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        inside = in_front & (col >= 0) & (col < camera.width) & (row >= 0) & \
            (row < camera.height)
        pixels = (row[inside] * camera.width + col[inside]).astype(np.intp)
        order = np.argsort(pixels, kind='stable')     # read the image in memory order
        pixels, points = pixels[order], flat[inside][order]
        self._lattice_of = (camera, points, pixels)
        return points, pixels

    def _cell_index(self, points_base: np.ndarray, pose: Pose2D) -> np.ndarray:
        """Flat cell index of (n, 2) base-frame points, -1 outside the grid."""
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        res = self.config.resolution_m
        ix = np.floor((pose.x + c * points_base[:, 0] - s * points_base[:, 1]) / res).astype(
            np.int64) - self.origin[0]
        iy = np.floor((pose.y + s * points_base[:, 0] + c * points_base[:, 1]) / res).astype(
            np.int64) - self.origin[1]
        n = self.cells
        inside = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
        return np.where(inside, iy * n + ix, -1)

    def _recentre(self, pose: Pose2D) -> None:
        """Roll the grid so that the vehicle is in its middle cell; cells that come in are
        unseen."""
        res, n = self.config.resolution_m, self.cells
        wanted = (math.floor(pose.x / res) - n // 2, math.floor(pose.y / res) - n // 2)
        dx, dy = wanted[0] - self.origin[0], wanted[1] - self.origin[1]
        if (dx, dy) == (0, 0):
            return
        for name, fill in (('seen_s', -np.inf), ('confidence', 0), ('unsafe_label', 0),
                           ('free_label', 0)):
            setattr(self, name, _shifted(getattr(self, name), dy, dx, fill))
        self.origin = wanted

    def view(self) -> MemoryView:
        """The memory at the last update's pose and stamp, for the guard (the plan's base
        frame must be the one at that stamp)."""
        if self.pose is None or self.stamp is None:
            raise ValueError('the memory has not been updated yet')
        return MemoryView(self, self.pose, self.stamp)

    def fresh(self) -> np.ndarray:
        """(H, W) cells seen within fade_s of the last update."""
        if self.stamp is None:
            return np.zeros_like(self.seen_s, dtype=bool)
        return self.seen_s >= self.stamp - self.config.fade_s

    def to_occupancy(self) -> OccupancyView:
        """The grid as occupancy: 0 free, 100 unsafe, -1 unknown (never seen or faded)."""
        fresh = self.fresh()
        data = np.where(fresh, np.where(self.confidence > 0, 100, 0), -1).astype(np.int8)
        res = self.config.resolution_m
        return OccupancyView(data=data, resolution_m=res, origin_x=self.origin[0] * res,
                             origin_y=self.origin[1] * res,
                             stamp=self.stamp if self.stamp is not None else 0.0)


class MemoryView:
    """The memory seen from the vehicle at one stamp: what the guard calls (GroundMemory)."""

    def __init__(self, memory: TraversabilityMemory, pose: Pose2D, stamp: float) -> None:
        self.memory, self.pose, self.stamp = memory, pose, stamp
        self._terrain: dict[int, np.ndarray] = {}

    def terrain_near(self, points_base: np.ndarray, gap_m: float) -> np.ndarray:
        """(n,) an unsafe terrain label (not a tracked class: the tracker checks those on
        the rectangle) remembered in a cell within gap_m of each point, else 0. The
        footprint samples are up to gap_m from any point of the rectangle, so a thin pole
        between two samples is still under the footprint."""
        memory = self.memory
        radius = max(0, math.ceil(gap_m / memory.config.resolution_m - 1e-9))
        if radius not in self._terrain:
            fresh = memory.seen_s >= self.stamp - memory.config.fade_s
            terrain = fresh & (memory.confidence > 0) & \
                (memory._kinds[memory.unsafe_label] == _UNSAFE)
            grid = np.where(terrain, memory.unsafe_label, 0).astype(np.uint8)
            wide = grid.copy()
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    if dy or dx:
                        np.maximum(wide, _shifted(grid, dy, dx, 0), out=wide)
            self._terrain[radius] = wide.reshape(-1)
        cell = memory._cell_index(np.asarray(points_base, dtype=float).reshape(-1, 2),
                                  self.pose)
        return np.where(cell >= 0, self._terrain[radius][np.maximum(cell, 0)], 0).astype(
            np.int64)

    def codes_at(self, points_base: np.ndarray) -> np.ndarray:
        memory = self.memory
        points = np.asarray(points_base, dtype=float).reshape(-1, 2)
        cell = memory._cell_index(points, self.pose)
        codes = np.full(len(points), NOT_REMEMBERED, dtype=np.int64)
        inside = np.flatnonzero(cell >= 0)
        flat = cell[inside]
        fresh = memory.seen_s.reshape(-1)[flat] >= self.stamp - memory.config.fade_s
        unsafe = memory.confidence.reshape(-1)[flat] > 0
        label = np.where(unsafe, memory.unsafe_label.reshape(-1)[flat],
                         memory.free_label.reshape(-1)[flat])
        codes[inside[fresh]] = label[fresh]
        return codes

    def moving_conflicts(self, trajectories: np.ndarray, dt_s: float
                         ) -> list[MovingConflict | None]:
        memory = self.memory
        if not memory.guard.config.tracking.enabled:
            return [None] * len(trajectories)
        return memory.tracker.conflicts(
            trajectories, dt_s, pose=(self.pose.x, self.pose.y, self.pose.yaw),
            stamp=self.stamp, footprint=memory.footprint,
            cell_m=memory.config.resolution_m)


def _at_edge(centres: np.ndarray, *, camera: CameraModel, pose: Pose2D,
             cell_m: float) -> np.ndarray:
    """(k,) which of the odometry cell `centres` have the ground a cell's diagonal nearer
    to the camera below the image (or behind the camera): the view's near edge cuts the
    region there. Ground beside the image is not a cut of the region's near face."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    dx, dy = centres[:, 0] - pose.x, centres[:, 1] - pose.y
    bx, by = c * dx + s * dy, -s * dx + c * dy
    rx, ry = bx - camera.mount_x, by - camera.mount_y
    reach = np.maximum(np.hypot(rx, ry), 1e-9)
    step = cell_m * math.sqrt(2.0) / reach
    nearer = np.column_stack([bx - rx * step, by - ry * step, np.zeros(len(bx))])
    uv, in_front = camera.project(nearer)
    return ~in_front | ((uv[:, 1] >= camera.height) & (uv[:, 0] >= 0)
                        & (uv[:, 0] < camera.width))


def _shifted(array: np.ndarray, dy: int, dx: int, fill: float) -> np.ndarray:
    """array moved so that out[i, j] = array[i + dy, j + dx]; fill where that is outside."""
    out = np.full_like(array, fill)
    h, w = array.shape
    if abs(dy) >= h or abs(dx) >= w:
        return out
    src_r, dst_r = slice(max(dy, 0), h + min(dy, 0)), slice(max(-dy, 0), h + min(-dy, 0))
    src_c, dst_c = slice(max(dx, 0), w + min(dx, 0)), slice(max(-dx, 0), w + min(-dx, 0))
    out[dst_r, dst_c] = array[src_r, src_c]
    return out


__all__ = ['MemoryUpdate', 'MemoryView', 'OccupancyView', 'Pose2D', 'TraversabilityMemory']
