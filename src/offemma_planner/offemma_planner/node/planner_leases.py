"""Which planner each of planner_node's workers plans with, ROS-free.

A parameter change swaps the node's planner while workers may still be planning with the
old one; a planner with a backend of its own (a model load) is retired, and closed only
once no worker plans with it any more. The worker that takes the next frame closes what it
is handed. Not thread-safe by itself: the node calls it under its one lock.
"""

from __future__ import annotations

from offemma_planner.planning.planner import Planner


class PlannerLeases:
    """The current planner, the retired ones not yet closed, and who plans since when."""

    def __init__(self, planner: Planner) -> None:
        self.current = planner
        self._retired: list[Planner] = []
        self._planning: dict[int, tuple[float, Planner]] = {}  # worker -> (since, planner)

    def replace(self, planner: Planner, *, retire: bool) -> None:
        """Make planner the current one; retire: the old one has a backend of its own to
        close (else the new one shares it)."""
        if retire:
            self._retired.append(self.current)
        self.current = planner

    def lease(self, worker: int, now: float) -> tuple[Planner, list[Planner]]:
        """The planner worker plans its frame with (planning since now), and the retired
        planners no other worker still plans with, now the caller's to close."""
        in_use = {id(planner) for _, planner in self._planning.values()}
        free = [p for p in self._retired if id(p) not in in_use]
        self._retired = [p for p in self._retired if id(p) in in_use]
        self._planning[worker] = (now, self.current)
        return self.current, free

    def release(self, worker: int) -> None:
        """worker is done with its frame (or never got one)."""
        self._planning.pop(worker, None)

    @property
    def in_flight(self) -> int:
        """How many workers plan now."""
        return len(self._planning)

    def busy_s(self, now: float) -> float:
        """For how long the longest-running frame has been planned (0: all idle)."""
        starts = [since for since, _ in self._planning.values()]
        return now - min(starts) if starts else 0.0

    def to_close(self) -> list[Planner]:
        """Every planner not yet closed, the current one last (for shutdown)."""
        return [*self._retired, self.current]
