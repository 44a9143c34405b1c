"""nav_msgs/Odometry -> EgoState, for rclpy and rosbags messages alike."""

from __future__ import annotations

import math
from typing import Any

from .ego import EgoState
from .stamps import stamp_to_sec

#: A quaternion shorter than this is no rotation at all (an unset orientation), not yaw 0.
MIN_QUATERNION_NORM = 1e-6


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a quaternion, in (-pi, pi]; normalised first, since the
    formula is not scale-invariant. ValueError for a zero (or non-finite) quaternion."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm >= MIN_QUATERNION_NORM or not math.isfinite(norm):
        raise ValueError(f'orientation quaternion ({x}, {y}, {z}, {w}) is not a rotation '
                         '(zero or non-finite length)')
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `yaw` about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def odometry_to_ego_state(msg: Any) -> EgoState:
    """The planar ego state of an Odometry message.

    Speed is the body-frame forward velocity (twist is in child_frame_id by the message's
    definition); yaw rate is twist.angular.z. Raises ValueError on non-finite values and on
    an orientation that is no rotation (a zero quaternion is not yaw 0).
    """
    pose = msg.pose.pose
    q = pose.orientation
    twist = msg.twist.twist
    stamp = stamp_to_sec(msg.header.stamp)
    try:
        yaw = quaternion_to_yaw(float(q.x), float(q.y), float(q.z), float(q.w))
    except ValueError as exc:
        raise ValueError(f'odometry at t={stamp:.3f}: {exc}') from exc
    state = EgoState(
        stamp=stamp,
        x=float(pose.position.x),
        y=float(pose.position.y),
        yaw=yaw,
        speed=float(twist.linear.x),
        yaw_rate=float(twist.angular.z),
    )
    if not all(math.isfinite(v) for v in (state.x, state.y, state.yaw, state.speed,
                                          state.yaw_rate)):
        raise ValueError(f'odometry at t={state.stamp:.3f} has non-finite values: {state}')
    return state
