"""The segment node's labels images by stamp, for the plan guard; ROS-free.

The frame planner_node plans (the overlay, mask or camera image) and the labels image of the
same stamp come on separate topics, usually at about the same moment. The buffer keeps the
newest few labels messages by stamp. The worker asks for its frame's stamp and waits a
bounded time for it. So a frame is judged on its own labels or on none (the guard then says
unseen), never on another frame's labels. The condition is the node's one lock: callers
hold it.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

#: Stamps closer than this are the same stamp (they come from one header, in nanoseconds).
STAMP_TOLERANCE_S = 1e-6


class LabelsBuffer:
    """The newest `capacity` labels messages by stamp; every method expects `cond` held."""

    def __init__(self, cond: threading.Condition, capacity: int = 8) -> None:
        if capacity < 1:
            raise ValueError('a labels buffer holds at least one message')
        self.cond = cond
        self.capacity = capacity
        self._by_stamp: OrderedDict[float, Any] = OrderedDict()

    def __len__(self) -> int:
        return len(self._by_stamp)

    def put(self, stamp: float, msg: Any) -> None:
        """Keep msg for its stamp. When full, the oldest stamp goes."""
        self._by_stamp[stamp] = msg
        self._by_stamp.move_to_end(stamp)
        while len(self._by_stamp) > self.capacity:
            self._by_stamp.popitem(last=False)
        self.cond.notify_all()

    def get(self, stamp: float) -> Any | None:
        """The message of this stamp, if it is here."""
        found = self._by_stamp.get(stamp)
        if found is not None:
            return found
        for kept, msg in self._by_stamp.items():
            if abs(kept - stamp) <= STAMP_TOLERANCE_S:
                return msg
        return None

    def wait_for(self, stamp: float, wait_s: float,
                 stopping: Callable[[], bool] = lambda: False) -> Any | None:
        """The message of this stamp, waiting up to wait_s for it; None if it does not come."""
        deadline = time.monotonic() + max(0.0, wait_s)
        while (found := self.get(stamp)) is None and not stopping():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.cond.wait(remaining)
        return found

    def reset(self) -> None:
        """Forget everything (time went back: old stamps may come again)."""
        self._by_stamp.clear()
