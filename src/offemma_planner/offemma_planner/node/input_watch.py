"""The lost-input rule of planner_node, ROS-free.

While the node is active, an input (the image it plans on, odometry) that received at
least once and then stays silent for longer than `input_timeout_s` is lost: the node
publishes one stop path (every pose at the vehicle's current pose, stamped now), so that a
follower stays put instead of driving the last plan, and reports ERROR naming the input and
its age until it comes back. A timeout of 0 turns the rule off (offemma-replay's own graph:
a lockstep replay sends no frame while one is planned). An input never received is not
lost, only waited for (WARN).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class InputLoss:
    """What one check found: the inputs lost with their ages (s), and whether the stop path
    is due now (the first check that finds an input lost since all were there)."""

    lost: tuple[tuple[str, float], ...]
    publish_stop: bool

    @property
    def message(self) -> str:
        return '; '.join(f'{name} input lost: no message for {age:.1f} s'
                         for name, age in self.lost)


@dataclass
class InputWatch:
    """Last receipt (monotonic s) by input name; see the module docstring."""

    timeout_s: float
    _received: dict[str, float] = field(default_factory=dict)
    _stopped: bool = False

    def received(self, name: str, now: float) -> None:
        self._received[name] = now

    def reset(self) -> None:
        """Deactivated (or cleaned up): forget the inputs; they are awaited afresh."""
        self._received.clear()
        self._stopped = False

    def check_only(self, now: float) -> str:
        """What is lost at now, as a status message ('' for nothing), changing nothing."""
        return InputLoss(self._lost(now), publish_stop=False).message

    def _lost(self, now: float) -> tuple[tuple[str, float], ...]:
        if self.timeout_s <= 0:
            return ()
        return tuple((name, now - when) for name, when in sorted(self._received.items())
                     if now - when > self.timeout_s)

    def check(self, now: float) -> InputLoss:
        """The inputs lost at now; publish_stop once per loss (again only after every input
        came back)."""
        lost = self._lost(now)
        due = bool(lost) and not self._stopped
        self._stopped = bool(lost)
        return InputLoss(lost, due)

    @property
    def stopped(self) -> bool:
        """Whether the stop path stands (an input is lost)."""
        return self._stopped
