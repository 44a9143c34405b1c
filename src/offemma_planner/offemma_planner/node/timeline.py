"""When time restarts (a bag replayed again, a simulator reset), ROS-free.

TimelineGuard watches the stamps of each input and of /clock. A stamp more than the
tolerance behind the newest one of its source means time went back: the guard starts a new
epoch and forgets every stamp seen, and the node drops what it buffered. After /clock jumps
back, messages of the old run still in flight (other topics race /clock) carry stamps ahead
of the new clock: for a short window they are stragglers to drop, not a second jump. The new
run's own messages can be ahead of its clock too (a replay sends odometry a little ahead of
/clock, for interpolation at the frame's stamp); a straggler is told from them by being
nearer the clock before the jump than the clock after it. A frame planned in an older epoch
is not published, and a plan never replaces a newer one.
"""

from __future__ import annotations

from enum import Enum

#: After /clock jumps back, messages stamped ahead of the new clock are taken for
#: stragglers of the previous run for this long (s, wall time).
STRAGGLER_WINDOW_S = 2.0


class Source(str, Enum):
    """The timelines the guard compares stamps within."""

    CLOCK = '/clock'
    ODOMETRY = 'odometry stamp'
    IMAGE = 'image stamp'


class TimelineGuard:
    """Newest stamp per source, the epoch, and the straggler window; see the module doc."""

    def __init__(self, tolerance_s: float, straggler_window_s: float = STRAGGLER_WINDOW_S
                 ) -> None:
        self.tolerance_s = tolerance_s
        self.straggler_window_s = straggler_window_s
        self.epoch = 0
        self._newest: dict[Source, float] = {}
        self._stragglers_until = 0.0
        self._clock_before_jump: float | None = None
        self._last_published: float | None = None

    def newest(self, source: Source) -> float | None:
        return self._newest.get(source)

    def is_straggler(self, stamp: float, wall_now: float) -> bool:
        """Whether an input stamp belongs to the run before /clock jumped back."""
        clock = self._newest.get(Source.CLOCK)
        before = self._clock_before_jump
        return (clock is not None and before is not None and wall_now <= self._stragglers_until
                and stamp > clock + self.tolerance_s
                and abs(stamp - before) < abs(stamp - clock))

    def observe(self, source: Source, stamp: float, wall_now: float) -> str | None:
        """Take a stamp; when it jumped back, start a new epoch and return why (a log line)."""
        newest = self._newest.get(source)
        jumped = newest is not None and stamp < newest - self.tolerance_s
        if jumped:
            self.epoch += 1
            self._newest.clear()
            self._last_published = None
            if source is Source.CLOCK:
                self._stragglers_until = wall_now + self.straggler_window_s
                self._clock_before_jump = newest
        self._newest[source] = stamp if newest is None or jumped else max(stamp, newest)
        return f'{source.value} {newest:.3f} -> {stamp:.3f}' if jumped else None

    def new_run(self) -> None:
        """A run told apart by an explicit start (the node deactivated, then activated), not
        by its stamps: a new epoch, so that whatever the run before left in flight is
        dropped by epoch, and no straggler window (nothing is guessed from /clock)."""
        self.epoch += 1
        self._newest.clear()
        self._last_published = None
        self._stragglers_until = 0.0
        self._clock_before_jump = None

    def is_current(self, epoch: int) -> bool:
        """Whether a frame of this epoch still belongs to the running timeline."""
        return epoch == self.epoch

    def is_stale(self, stamp: float) -> bool:
        """Whether a plan for this stamp would come after one for a newer frame."""
        return self._last_published is not None and stamp <= self._last_published

    def published(self, stamp: float) -> None:
        self._last_published = stamp
