"""planner_node's outputs: the Path, the chains, the reasoning record, the guard's
traversability grid and /diagnostics.

The node hands its publishers over; this puts each plan into the frame path_frame asks for
(path_frame.in_odometry_frame), builds the messages and publishes them, and builds the stop
path an input loss publishes and the OccupancyGrid of the guard's memory. A publish while
the context shuts down is ignored: the node may be stopping under a worker. `active` false
(a lifecycle node deactivated) publishes nothing at all.
"""

from __future__ import annotations

import array
import contextlib
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

from nav_msgs.msg import MapMetaData, OccupancyGrid
from std_msgs.msg import String

from offemma_msgs_py import encode_reasoning, sec_to_sec_nanosec, topics
from offemma_msgs_py.qos import MAP_QOS
from offemma_planner.guard.memory import OccupancyView
from offemma_planner.node.chain_markers import chain_markers
from offemma_planner.node.path_frame import (
    ORIGIN,
    EgoPose,
    in_odometry_frame,
    path_poses,
    stop_poses,
)
from offemma_planner.node.path_output import poses_to_path
from offemma_planner.planning.planner import PlanResult

#: The odometry frame a Path is put in when the odometry's header names none (REP 105).
DEFAULT_ODOMETRY_FRAME = 'odom'


@dataclass(frozen=True)
class PathFrame:
    """Where a Path goes: its frame, and the ego pose its points are moved by."""

    frame_id: str
    ego: EgoPose

#: The traversability grid's publisher: type, topic (under the node's namespace) and QoS
#: (a map's: transient local, reliable, depth 1).
GRID_OUTPUT = (OccupancyGrid, topics.GUARD_TRAVERSABILITY, MAP_QOS)


def path_frame_of(path_frame: str, base_frame: str, odometry_frame: str,
                  ego: EgoPose | None) -> PathFrame:
    """The frame and ego pose of a frame's Path (ego: the pose at its stamp, None without
    odometry, where a plan stays relative to the vehicle)."""
    odom = odometry_frame or DEFAULT_ODOMETRY_FRAME
    if ego is not None and in_odometry_frame(path_frame, base_frame, odom):
        return PathFrame(odom, ego)
    return PathFrame(base_frame, ORIGIN)


def occupancy_grid(types: Any, view: OccupancyView, frame_id: str) -> OccupancyGrid:
    """The nav_msgs/OccupancyGrid of the memory's view, in frame_id (the odometry frame),
    stamped (and map_load_time) with the frame that updated it; the origin is cell [0, 0]'s
    outer corner, unrotated."""
    sec, nanosec = sec_to_sec_nanosec(view.stamp)
    stamp = types.Time(sec=sec, nanosec=nanosec)
    origin = types.Pose(position=types.Point(x=float(view.origin_x), y=float(view.origin_y),
                                             z=0.0),
                        orientation=types.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
    info = MapMetaData(map_load_time=stamp, resolution=float(view.resolution_m),
                       width=view.width, height=view.height, origin=origin)
    return OccupancyGrid(header=types.Header(stamp=stamp, frame_id=frame_id), info=info,
                         data=array.array('b', view.data.astype('int8').tobytes()))


class PlannerOutputs:
    """The node's publishers and how each message is built; see the module docstring."""

    def __init__(self, types: Any, *, path: Any, chains: Any, reasoning: Any,
                 diagnostics: Any, grid: Any = None) -> None:
        self.types = types
        self.path, self.chains = path, chains
        self.reasoning, self.diagnostics = reasoning, diagnostics
        self.grid_publisher = grid
        self.active = True

    def record(self, record: dict[str, Any]) -> None:
        if self.active:
            with contextlib.suppress(Exception):  # context shut down while stopping
                self.reasoning.publish(String(data=encode_reasoning(record)))

    def plan(self, result: PlanResult, header_stamp: Any, stamp: float, *, dt_s: float,
             where: PathFrame, unsafe: Collection[int] = ()) -> None:
        """The plan's Path (when it has a trajectory) and its chains, in where's frame."""
        if not self.active:
            return
        with contextlib.suppress(Exception):
            if result.trajectory is not None:
                poses = path_poses(result.trajectory, where.ego)
                self.path.publish(poses_to_path(self.types, poses, header_stamp, stamp,
                                                frame_id=where.frame_id, dt_s=dt_s))
            header = self.types.Header(stamp=header_stamp, frame_id=where.frame_id)
            self.chains.publish(chain_markers(self.types, result, header, unsafe, where.ego))

    def stop(self, now_s: float, where: PathFrame) -> None:
        """The stop path: every pose at the vehicle (where.ego), all stamped now."""
        if not self.active:
            return
        sec, nanosec = sec_to_sec_nanosec(now_s)
        stamp = self.types.Time(sec=sec, nanosec=nanosec)
        with contextlib.suppress(Exception):
            self.path.publish(poses_to_path(self.types, stop_poses(where.ego), stamp, now_s,
                                            frame_id=where.frame_id, dt_s=0.0))

    def grid(self, view: OccupancyView, frame_id: str) -> None:
        """The guard's traversability grid (when the node has its publisher)."""
        if self.active and self.grid_publisher is not None:
            with contextlib.suppress(Exception):
                self.grid_publisher.publish(occupancy_grid(self.types, view, frame_id))

    def diagnostic_array(self, array: Any) -> None:
        """/diagnostics go out whether active or not (an inactive node says why)."""
        with contextlib.suppress(Exception):
            self.diagnostics.publish(array)
