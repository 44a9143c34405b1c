"""nav_msgs/Odometry -> EgoState, for rclpy and rosbags messages alike."""

from __future__ import annotations

import math
from typing import Any

from .ego import EgoState
from .stamps import stamp_to_sec


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a quaternion, in (-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `yaw` about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def odometry_to_ego_state(msg: Any) -> EgoState:
    """The planar ego state of an Odometry message.

    Speed is the body-frame forward velocity (twist is in child_frame_id by the message's
    definition); yaw rate is twist.angular.z. Raises ValueError on non-finite values.
    """
    pose = msg.pose.pose
    q = pose.orientation
    twist = msg.twist.twist
    state = EgoState(
        stamp=stamp_to_sec(msg.header.stamp),
        x=float(pose.position.x),
        y=float(pose.position.y),
        yaw=quaternion_to_yaw(q.x, q.y, q.z, q.w),
        speed=float(twist.linear.x),
        yaw_rate=float(twist.angular.z),
    )
    if not all(math.isfinite(v) for v in (state.x, state.y, state.yaw, state.speed,
                                          state.yaw_rate)):
        raise ValueError(f'odometry at t={state.stamp:.3f} has non-finite values: {state}')
    return state
