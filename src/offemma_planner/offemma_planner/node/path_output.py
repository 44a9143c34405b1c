"""nav_msgs/Path messages of planner_node from path_frame's poses: the plan, and the stop
path published when an input is lost (every pose at the vehicle, stamped now)."""

from __future__ import annotations

from typing import Any

import numpy as np

from offemma_msgs_py import yaw_to_quaternion
from offemma_msgs_py.path import make_header


def poses_to_path(types: Any, poses: np.ndarray, header_stamp: Any, stamp_sec: float, *,
                  frame_id: str, dt_s: float) -> Any:
    """A Path of (n, 3) x, y, yaw poses, pose i stamped stamp_sec + i*dt_s (dt_s 0: all at
    the stamp), the Path's header exactly `header_stamp` (the image's, no float round trip)."""
    stamped = []
    for i, (x, y, yaw) in enumerate(np.asarray(poses, dtype=float)):
        qx, qy, qz, qw = yaw_to_quaternion(float(yaw))
        pose = types.Pose(position=types.Point(x=float(x), y=float(y), z=0.0),
                          orientation=types.Quaternion(x=qx, y=qy, z=qz, w=qw))
        header = (types.Header(stamp=header_stamp, frame_id=frame_id) if i == 0 or dt_s == 0
                  else make_header(types, stamp_sec + i * dt_s, frame_id))
        stamped.append(types.PoseStamped(header=header, pose=pose))
    return types.Path(header=types.Header(stamp=header_stamp, frame_id=frame_id), poses=stamped)
