"""The plan guard's traversability grids as a replay recorded them, read back for the plots.

planner_node sends its memory as a nav_msgs/OccupancyGrid on `offemma/guard/traversability`
(docs/guard.md) and the replay records each one into replay.mcap at its own stamp (the
stamp of the frame that updated it). Here each grid becomes a `GuardGrid`: its stamp, frame,
cells (0 free, 100 unsafe, -1 unknown) and where the cells lie; `grid_at` gives the newest
grid a frame had, `GuardGrid.corners_in` puts the cells into a frame's ego view.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from offemma_msgs_py import stamp_to_ns
from offemma_msgs_py import topics as topic_names

GRID_TYPE = 'nav_msgs/msg/OccupancyGrid'
#: OccupancyGrid values at or above this are unsafe (the memory sends 0 and 100 only).
UNSAFE_AT = 50


class GridReadError(Exception):
    """A recording whose grids cannot be read; one line naming the file."""


@dataclass(frozen=True)
class GuardGrid:
    """One grid: cells[row, col] with x along a row, cell [0, 0]'s outer corner at `origin`
    (x, y, yaw in `frame_id`), `resolution` metres a cell."""

    stamp: float
    frame_id: str
    resolution: float
    origin: tuple[float, float, float]
    cells: np.ndarray

    @property
    def unsafe(self) -> np.ndarray:
        return self.cells >= UNSAFE_AT

    @property
    def free(self) -> np.ndarray:
        return (self.cells >= 0) & (self.cells < UNSAFE_AT)

    def corners_in(self, pose: tuple[float, float, float]) -> np.ndarray:
        """(height + 1, width + 1, 2) cell corners in the ego frame of `pose` (x, y, yaw in
        the grid's frame): x forward, y left."""
        height, width = self.cells.shape
        ox, oy, oyaw = self.origin
        col, row = np.meshgrid(np.arange(width + 1) * self.resolution,
                               np.arange(height + 1) * self.resolution)
        gx = ox + math.cos(oyaw) * col - math.sin(oyaw) * row
        gy = oy + math.sin(oyaw) * col + math.cos(oyaw) * row
        x0, y0, yaw = pose
        dx, dy = gx - x0, gy - y0
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def grid_of(msg: Any) -> GuardGrid:
    """A deserialised OccupancyGrid (rosbags or rclpy) as a GuardGrid."""
    info = msg.info
    cells = np.asarray(msg.data, dtype=np.int8).reshape(int(info.height), int(info.width))
    p = info.origin.position
    return GuardGrid(stamp=stamp_to_ns(msg.header.stamp) * 1e-9,
                     frame_id=str(msg.header.frame_id), resolution=float(info.resolution),
                     origin=(float(p.x), float(p.y), _yaw(info.origin.orientation)),
                     cells=cells)


def recordings(folder: Path) -> list[Path]:
    """A replay folder's replay.mcap and the replay.partN.mcap a resumed replay adds."""
    folder = Path(folder)
    return sorted(p for p in [folder / 'replay.mcap', *folder.glob('replay.part*.mcap')]
                  if p.is_file())


def read_guard_grids(paths: Iterable[Path]) -> list[GuardGrid]:
    """Every guard grid in these recordings, by stamp (any namespace's topic)."""
    grids: list[GuardGrid] = []
    for path in paths:
        try:
            with AnyReader([Path(path)]) as reader:
                wanted = [c for c in reader.connections if c.msgtype == GRID_TYPE
                          and c.topic.endswith(topic_names.GUARD_TRAVERSABILITY)]
                grids.extend(grid_of(reader.deserialize(raw, c.msgtype))
                             for c, _, raw in reader.messages(connections=wanted))
        except Exception as exc:   # rosbags raises many kinds: one line naming the file
            raise GridReadError(f'{path}: guard grids not readable: {exc}') from exc
    return sorted(grids, key=lambda g: g.stamp)


def grid_at(grids: Sequence[GuardGrid], stamp: float, tolerance_s: float = 1e-3
            ) -> GuardGrid | None:
    """The newest grid at `stamp` (its stamp at most `stamp`): what the guard remembered
    after that frame, or after the last frame that sent a grid; None before the first."""
    best = None
    for grid in grids:
        if grid.stamp <= stamp + tolerance_s and (best is None or grid.stamp >= best.stamp):
            best = grid
    return best
