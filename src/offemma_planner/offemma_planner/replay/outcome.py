"""What the graph answered for one frame, as an outcome to score: its reasoning record and
its Path (the plan) combined, or why there is none. No ROS import: a Path is read by its
fields."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offemma_msgs_py import quaternion_to_yaw, stamp_to_ns
from offemma_planner.evaluation.bags import FrameRef
from offemma_planner.evaluation.scoring import Prediction


@dataclass
class FrameOutcome:
    """What the graph answered for one frame (or why it did not)."""

    ref: FrameRef
    stamp: float
    reasoning: dict[str, Any] | None
    prediction: Prediction | None
    chains: list[Any]
    failure: str | None
    latency_s: float | None
    rgb: np.ndarray | None = field(default=None, repr=False)


def prediction_of_path(msg: Any) -> Prediction | None:
    """The plan of a nav_msgs/Path: poses at their stamps' offsets, the origin dropped."""
    t0 = stamp_to_ns(msg.header.stamp)
    offsets, xy = [], []
    # A Path in the odometry frame (an external graph's default) starts at the vehicle, at
    # its yaw: moved back by that pose it is the plan in the vehicle frame again. A Path in
    # the vehicle frame starts at (0, 0) and is read as it is.
    first = msg.poses[0].pose if msg.poses else None
    x0, y0 = (float(first.position.x), float(first.position.y)) if first else (0.0, 0.0)
    try:
        q = first.orientation if first else None
        yaw0 = quaternion_to_yaw(q.x, q.y, q.z, q.w) if q is not None else 0.0
    except ValueError:   # no orientation set: taken as the vehicle frame
        yaw0 = 0.0
    for pose in msg.poses:
        offset = (stamp_to_ns(pose.header.stamp) - t0) * 1e-9
        point = (float(pose.pose.position.x), float(pose.pose.position.y))
        if x0 or y0:
            dx, dy = point[0] - x0, point[1] - y0
            point = (math.cos(yaw0) * dx + math.sin(yaw0) * dy,
                     -math.sin(yaw0) * dx + math.cos(yaw0) * dy)
        if offset <= 1e-9:
            continue
        offsets.append(offset)
        xy.append(point)
    if not xy:
        return None
    return Prediction(offsets=np.array(offsets), xy=np.array(xy))


def outcome_of(ref: FrameRef, record: dict[str, Any] | None, path: Any | None,
               latency_s: float | None, failure_if_none: str) -> FrameOutcome:
    """Combine a frame's reasoning record and Path into an outcome to score."""
    stamp = ref.stamp
    if record is None:
        return FrameOutcome(ref=ref, stamp=stamp, reasoning=None, prediction=None, chains=[],
                            failure=failure_if_none, latency_s=latency_s)
    chains = [c.get('trajectory') for c in record.get('chains') or []
              if isinstance(c, dict) and c.get('trajectory')]
    prediction = prediction_of_path(path) if path is not None else None
    trajectory = record.get('trajectory')
    if prediction is None and trajectory:
        try:
            prediction = Prediction.from_steps(trajectory, float(record.get('dt_s') or 1.0))
        except (TypeError, ValueError):
            prediction = None
    failure = record.get('failure')
    if trajectory is None:
        prediction = None
        failure = failure or 'no_plan'
    return FrameOutcome(ref=ref, stamp=stamp, reasoning=record, prediction=prediction,
                        chains=chains, failure=failure, latency_s=latency_s)
