"""A planned trajectory (n x 2 array of x, y in the base frame) <-> nav_msgs/Path."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .odometry import yaw_to_quaternion
from .stamps import sec_to_sec_nanosec
from .types import MsgTypes


def make_header(types: MsgTypes, stamp_sec: float, frame_id: str) -> Any:
    """A std_msgs/Header at float seconds."""
    sec, nanosec = sec_to_sec_nanosec(stamp_sec)
    stamp = types.Time(sec=sec, nanosec=nanosec)
    if 'seq' in getattr(types.Header, '__dataclass_fields__', {}):  # ROS 1 typestore Header
        return types.Header(seq=0, stamp=stamp, frame_id=frame_id)
    return types.Header(stamp=stamp, frame_id=frame_id)


def trajectory_to_path(types: MsgTypes, xy: np.ndarray, stamp_sec: float, frame_id: str,
                       dt: float, *, include_origin: bool = True) -> Any:
    """A Path of the trajectory, pose i stamped stamp + i*dt, heading along the path.

    The ego origin (0, 0) at the image stamp is the first pose when include_origin is set,
    so that RViz draws the path from the vehicle.
    """
    points = np.asarray(xy, dtype=float).reshape(-1, 2)
    if include_origin:
        points = np.vstack([np.zeros((1, 2)), points])
        times = [stamp_sec + i * dt for i in range(len(points))]
    else:
        times = [stamp_sec + (i + 1) * dt for i in range(len(points))]
    poses = []
    for i, (x, y) in enumerate(points):
        j = min(i + 1, len(points) - 1)
        k = j - 1 if j == i else i
        dx, dy = points[j] - points[k]
        yaw = math.atan2(dy, dx) if (dx or dy) else 0.0
        qx, qy, qz, qw = yaw_to_quaternion(yaw)
        pose = types.Pose(position=types.Point(x=float(x), y=float(y), z=0.0),
                          orientation=types.Quaternion(x=qx, y=qy, z=qz, w=qw))
        poses.append(types.PoseStamped(header=make_header(types, times[i], frame_id), pose=pose))
    return types.Path(header=make_header(types, stamp_sec, frame_id), poses=poses)


def path_to_trajectory(msg: Any, drop_origin: bool = True) -> np.ndarray:
    """The (n, 2) x, y of a Path; the leading origin pose is dropped when it is at (0, 0)."""
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses], dtype=float)
    xy = xy.reshape(-1, 2)
    if drop_origin and len(xy) and np.allclose(xy[0], 0.0):
        xy = xy[1:]
    return xy

