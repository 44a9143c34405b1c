"""The frame planner_node publishes its Path in, and the poses in it, ROS-free.

A plan is planned in the vehicle frame at the image stamp (x forward, y left, from the
origin). A controller (nav2, a topic-based follower) wants a fixed frame: by default
(`path_frame: odometry`) the Path is in the odometry's frame (REP 105 `odom`), each point
moved by the ego pose at the frame's stamp, interpolated from the odometry buffer. With
`path_frame: base` it stays in `base_frame`, relative to the vehicle at the stamp (the
replay's scorer and the plan guard's camera projection read that form). A base_frame that
names the odometry's own frame is never a relabelling: the points are moved into it.
Orientation follows the path; the first pose is the vehicle's (its yaw, not the chord).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offemma_msgs_py import EgoState

PATH_FRAMES = ('odometry', 'base')


@dataclass(frozen=True)
class EgoPose:
    """The vehicle's planar pose in the odometry frame at one stamp."""

    x: float
    y: float
    yaw: float


#: The vehicle frame's own origin: the pose a base-form path is drawn from.
ORIGIN = EgoPose(0.0, 0.0, 0.0)


def pose_at(states: Sequence[EgoState], stamp: float) -> EgoPose | None:
    """The ego pose at stamp, interpolated between the states around it (states oldest
    first, as OdometryBuffer holds them; yaw along the shorter arc); past the newest stamp
    (a frame is planned on odometry up to 0.1 s behind it) the newest state driven on at its
    speed and yaw rate; before the oldest, the oldest's pose. None without states."""
    if not states:
        return None
    stamps = [s.stamp for s in states]
    j = bisect.bisect_right(stamps, stamp)
    if j == 0:
        first = states[0]
        return EgoPose(first.x, first.y, first.yaw)
    if j == len(states):   # odometry within its tolerance behind the stamp: drive on
        return advanced(states[-1], stamp - states[-1].stamp)
    a, b = states[j - 1], states[j]
    w = (stamp - a.stamp) / (b.stamp - a.stamp) if b.stamp > a.stamp else 0.0
    turn = math.remainder(b.yaw - a.yaw, math.tau)
    return EgoPose(a.x + w * (b.x - a.x), a.y + w * (b.y - a.y),
                   math.remainder(a.yaw + w * turn, math.tau))


def advanced(state: EgoState, dt: float) -> EgoPose:
    """The pose of state after dt seconds at its speed and yaw rate (the exact arc)."""
    turn = state.yaw_rate * dt
    if abs(turn) < 1e-9:
        forward, left = state.speed * dt, 0.0
    else:
        radius = state.speed / state.yaw_rate
        forward, left = radius * math.sin(turn), radius * (1.0 - math.cos(turn))
    cos, sin = math.cos(state.yaw), math.sin(state.yaw)
    return EgoPose(state.x + cos * forward - sin * left, state.y + sin * forward + cos * left,
                   math.remainder(state.yaw + turn, math.tau))


def in_odometry_frame(path_frame: str, base_frame: str, odometry_frame: str) -> bool:
    """Whether the Path goes in the odometry's frame: asked for (path_frame odometry), or
    base_frame names that frame (moving the points, never relabelling them)."""
    if path_frame not in PATH_FRAMES:
        raise ValueError(f'path_frame {path_frame!r} is not one of {", ".join(PATH_FRAMES)}')
    return path_frame == 'odometry' or (bool(odometry_frame) and base_frame == odometry_frame)


def path_poses(xy: np.ndarray, ego: EgoPose) -> np.ndarray:
    """(n+1, 3) x, y, yaw of the path: the vehicle at ego first (at its yaw), then each
    plan point (vehicle frame at the stamp) moved by ego, heading along the path (the last
    keeps the heading of the segment into it)."""
    points = np.vstack([np.zeros((1, 2)), np.asarray(xy, dtype=float).reshape(-1, 2)])
    cos, sin = math.cos(ego.yaw), math.sin(ego.yaw)
    world = np.column_stack([ego.x + cos * points[:, 0] - sin * points[:, 1],
                             ego.y + sin * points[:, 0] + cos * points[:, 1]])
    yaws = np.empty(len(world))
    yaws[0] = ego.yaw
    for i in range(1, len(world)):
        j = min(i + 1, len(world) - 1)
        k = i - 1 if j == i else i
        dx, dy = world[j] - world[k]
        yaws[i] = math.atan2(dy, dx) if (dx or dy) else yaws[i - 1]
    return np.column_stack([world, yaws])


def stop_poses(ego: EgoPose, count: int = 2) -> np.ndarray:
    """(count, 3) poses all at ego: a path a follower stays put on."""
    return np.tile([ego.x, ego.y, ego.yaw], (max(1, count), 1)).astype(float)
