"""The ego state the planner reasons about, independent of any message library."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EgoState:
    """One odometry sample in a planar world frame.

    stamp is seconds (sim or wall time), x/y metres, yaw radians (counter-clockwise from x),
    speed m/s along the body x axis (negative when reversing), yaw_rate rad/s.
    """

    stamp: float
    x: float
    y: float
    yaw: float
    speed: float
    yaw_rate: float
