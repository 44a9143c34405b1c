"""The frames planner_node plans next, and the workers' wait for them, ROS-free.

By default one slot: a newer frame supersedes the one waiting (the node plans the newest
frame). With max_in_flight K > 1 (an evaluation keeping a model server busy) up to K frames
wait, oldest first, for the K workers; only a frame beyond K supersedes the oldest. A
worker takes a frame once odometry covers its stamp, or once the frame has waited
history.wait_s, so that a frame is planned on the history it needs or skipped for want of
it, never held forever. Covering means odometry within 0.1 s of the stamp
(STAMP_TOLERANCE_S: a camera and odometry on different clocks), or past it with
history.wait_past_stamp or frames in flight, where odometry runs ahead of the frames. The
slot's condition is the node's one lock: callers hold it.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from offemma_planner.core.history import EgoHistory, OdometryBuffer
from offemma_planner.planning.planner_config import PlannerConfig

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
    """The frames not yet planned (at most `capacity`, oldest first); every method expects
    `cond` held."""

    def __init__(self, odometry: OdometryBuffer, capacity: int = 1) -> None:
        if capacity < 1:
            raise ValueError(f'frame slot capacity must be >= 1, got {capacity}')
        self.cond = threading.Condition()
        self.odometry = odometry
        self.capacity = capacity
        self._waiting: collections.deque[Frame] = collections.deque()
        self.stopping = False

    @property
    def pending(self) -> Frame | None:
        """The frame a worker takes next (the oldest waiting), or None."""
        return self._waiting[0] if self._waiting else None

    def put(self, frame: Frame) -> Frame | None:
        """Queue frame; returns the frame it superseded (the oldest, when more than
        `capacity` wait)."""
        self._waiting.append(frame)
        superseded = self._waiting.popleft() if len(self._waiting) > self.capacity else None
        self.cond.notify_all()
        return superseded

    def odometry_added(self) -> None:
        """Wake the workers waiting for odometry to cover a frame. Only a waiting frame
        waits for odometry: with none (the usual case, 50 Hz odometry between 10 Hz frames)
        the workers are left asleep instead of woken for every sample."""
        if self._waiting:
            self.cond.notify_all()

    def drop(self) -> bool:
        """Forget the waiting frames (time went back); whether there was one."""
        dropped = bool(self._waiting)
        self._waiting.clear()
        self.cond.notify_all()
        return dropped

    def stop(self) -> None:
        self.stopping = True
        self.cond.notify_all()

    def take(self, config: Callable[[], PlannerConfig]) -> Frame | None:
        """Block until a frame is there and odometry covers its stamp, or it has waited
        config().history_wait_s since it arrived; it then leaves the slot. None once
        stopping."""
        while True:
            while not self._waiting and not self.stopping:
                self.cond.wait()
            if self.stopping:
                return None
            frame = self._waiting[0]
            cfg = config()
            deadline = frame.received + cfg.history_wait_s
            # Where odometry runs ahead of the frames (a lockstep replay; frames in flight,
            # whose odometry is sent before the next frames), wait for the sample past the
            # stamp (interpolation, not the last state held): the history is then the same
            # however late DDS delivers odometry behind a burst of it or of images.
            past_stamp = cfg.history_wait_past_stamp or self.capacity > 1
            tolerance = 0.0 if past_stamp else None
            while (not self.stopping and self.pending is frame
                   and not self._covered(frame.stamp, tolerance)):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self.cond.wait(remaining)
            if self.stopping:
                return None
            if self.pending is frame:
                self._waiting.popleft()
                self.cond.notify_all()  # the next frame, for another worker
                return frame
            # superseded, dropped or taken by another worker while it waited: the next one

    def _covered(self, stamp: float, tolerance_s: float | None) -> bool:
        if tolerance_s is None:
            return self.odometry.covers(stamp)
        return self.odometry.covers(stamp, tolerance_s)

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
