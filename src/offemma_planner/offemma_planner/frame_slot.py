"""The frame planner_node plans next, and the worker's wait for it, ROS-free.

One slot: a newer frame supersedes the one waiting (the node plans the newest frame). The
worker takes a frame once odometry covers its stamp, or once the frame has waited
history.wait_s, so that a frame is planned on the history it needs or skipped for want of
it, never held forever. The slot's condition is the node's one lock: callers hold it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .history import EgoHistory, OdometryBuffer
from .planner_config import PlannerConfig

#: A frame's ego history, or why it has none (a skip reason and its detail).
FrameHistory = EgoHistory | tuple[str, str]


@dataclass
class Frame:
    """A received image waiting to be planned."""

    msg: Any
    stamp: float
    received: float      # time.monotonic() at receipt
    epoch: int           # the time-jump epoch it belongs to


class FrameSlot:
    """The newest frame not yet planned; every method expects `cond` held."""

    def __init__(self, odometry: OdometryBuffer) -> None:
        self.cond = threading.Condition()
        self.odometry = odometry
        self.pending: Frame | None = None
        self.stopping = False

    def put(self, frame: Frame) -> Frame | None:
        """Make frame the next one; returns the frame it superseded."""
        superseded, self.pending = self.pending, frame
        self.cond.notify_all()
        return superseded

    def drop(self) -> bool:
        """Forget the waiting frame (time went back); whether there was one."""
        dropped, self.pending = self.pending is not None, None
        self.cond.notify_all()
        return dropped

    def stop(self) -> None:
        self.stopping = True
        self.cond.notify_all()

    def take(self, wait_s: Callable[[], float]) -> Frame | None:
        """Block until a frame is there and odometry covers its stamp, or it has waited
        wait_s() since it arrived; it then leaves the slot. None once stopping."""
        while True:
            while self.pending is None and not self.stopping:
                self.cond.wait()
            if self.stopping:
                return None
            frame = self.pending
            assert frame is not None
            deadline = frame.received + wait_s()
            while (not self.stopping and self.pending is frame
                   and not self.odometry.covers(frame.stamp)):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self.cond.wait(remaining)
            if self.stopping:
                return None
            if self.pending is frame:
                self.pending = None
                return frame
            # superseded or dropped while it waited: wait for the next one

    def history(self, stamp: float, cfg: PlannerConfig) -> FrameHistory:
        """The ego history at a taken frame's stamp from the buffered odometry (only the
        states of its window are read), or why there is none."""
        latest = self.odometry.latest_stamp
        if latest is None:
            return 'no_odometry', 'no odometry received yet'
        if not self.odometry.covers(stamp):
            return 'odometry_behind', (f'odometry ends at {latest:.3f}, before the frame stamp '
                                       f'{stamp:.3f} (waited {cfg.history_wait_s:.2f} s)')
        try:
            return self.odometry.history(stamp, cfg.history_step_s, cfg.history_steps,
                                         cfg.history_min_speed_mps)
        except ValueError as exc:
            return 'no_history', str(exc)
