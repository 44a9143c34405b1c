"""The camera frames waiting for segment_node's worker, ROS-free.

A vehicle wants the newest frame: with capacity 1 a frame that arrives while the worker is
busy replaces the one waiting, and the one replaced is counted as dropped. A replay with
frames in flight sends K frames ahead and wants every one segmented in order: with capacity
K the worker takes them oldest first, and only a frame beyond K waiting drops the oldest.
"""

from __future__ import annotations

import collections
import threading
from typing import Any


class FrameQueue:
    """Up to `capacity` frames, oldest first; put() never blocks, get() waits for one."""

    def __init__(self, capacity: int = 1) -> None:
        if capacity < 1:
            raise ValueError(f'a frame queue holds at least 1 frame, not {capacity}')
        self.capacity = capacity
        self.dropped = 0
        self._frames: collections.deque[Any] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False

    def put(self, frame: Any) -> None:
        """Queue a frame; the oldest waiting one is dropped (and counted) when full."""
        with self._cond:
            if len(self._frames) >= self.capacity:
                self._frames.popleft()
                self.dropped += 1
            self._frames.append(frame)
            self._cond.notify()

    def get(self) -> Any | None:
        """The oldest waiting frame, once there is one; None once closed."""
        with self._cond:
            while not self._frames and not self._closed:
                self._cond.wait()
            if self._closed:
                return None
            return self._frames.popleft()

    def close(self) -> None:
        """Wake the waiting get() with None; frames still waiting are left unprocessed."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return len(self._frames)


__all__ = ['FrameQueue']
