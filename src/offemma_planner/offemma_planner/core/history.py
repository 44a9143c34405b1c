"""Ego history: (speed m/s, curvature 1/m) at a fixed step before the frame's stamp.

The model is told how the vehicle moved over the last few seconds (the paper's "historical
ego driving state"). Odometry arrives at its own rate, so the samples are interpolated at
stamp - k*step; nothing before the first odometry state is invented.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from offemma_msgs_py import EgoState

#: How far (s) a frame's stamp may lie after the newest odometry state and still be answered
#: with that state's values: camera and odometry are stamped by different clocks and rates.
STAMP_TOLERANCE_S = 0.1


@dataclass(frozen=True)
class EgoHistory:
    """Samples oldest first; the last one is at the frame's stamp.

    speeds m/s, curvatures 1/m, times s relative to the stamp (e.g. -4, -3, ..., 0).
    complete is False when odometry did not cover the whole window (then the missing
    oldest samples are absent, never invented). yaw_rates rad/s and yaws rad (unwrapped,
    relative to the yaw at the stamp) come with each sample.
    """

    times: tuple[float, ...]
    speeds: tuple[float, ...]
    curvatures: tuple[float, ...]
    complete: bool
    yaw_rates: tuple[float, ...] = ()
    yaws: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.times)
        if len(self.speeds) != n or len(self.curvatures) != n:
            raise ValueError(f'ego history needs one speed and curvature per time: '
                             f'{n} times, {len(self.speeds)} speeds, '
                             f'{len(self.curvatures)} curvatures')
        for name in ('yaw_rates', 'yaws'):
            if len(getattr(self, name)) not in (0, n):
                raise ValueError(f'ego history {name} must be empty or one per time')

    def __len__(self) -> int:
        return len(self.times)

    @property
    def empty(self) -> bool:
        return not self.times


def _finite_state(state: EgoState) -> bool:
    return all(math.isfinite(v) for v in (state.stamp, state.x, state.y, state.yaw,
                                          state.speed, state.yaw_rate))


def curvature_of(speed: float, yaw_rate: float, min_speed_mps: float) -> float:
    """yaw_rate / speed, or 0 when the vehicle is (nearly) stopped: the ratio means nothing
    there and would blow up."""
    if abs(speed) < min_speed_mps or speed == 0.0:
        return 0.0
    return yaw_rate / speed


def _unwrapped_yaws(states: Sequence[EgoState]) -> list[float]:
    yaws = [states[0].yaw]
    for state in states[1:]:
        step = math.remainder(state.yaw - yaws[-1], math.tau)
        yaws.append(yaws[-1] + step)
    return yaws


def build_history(states: Sequence[EgoState], stamp: float, step_s: float = 1.0,
                  steps: int = 5, min_speed_mps: float = 0.3, *,
                  tolerance_s: float = STAMP_TOLERANCE_S,
                  max_gap_s: float | None = None) -> EgoHistory:
    """The ego history at stamp - k*step_s, k = steps-1 .. 0 (oldest first).

    Speed, yaw rate and (unwrapped) yaw are interpolated linearly between the odometry
    states around each sample time; curvature = yaw_rate / speed with the low-speed guard.
    Samples before the first state are absent and complete is False; so are samples inside
    a gap between states longer than max_gap_s (None: interpolate across any gap).
    Non-finite states are ignored. Raises ValueError when there is no odometry at all or
    when the stamp lies more than tolerance_s after the newest state: odometry has not
    caught up yet, and the caller should wait or skip the frame.
    """
    usable = sorted((s for s in states if _finite_state(s)), key=lambda s: s.stamp)
    return _history_of_sorted(usable, stamp, step_s, steps, min_speed_mps,
                              tolerance_s=tolerance_s, max_gap_s=max_gap_s)


def _history_of_sorted(usable: Sequence[EgoState], stamp: float, step_s: float, steps: int,
                       min_speed_mps: float, *, tolerance_s: float = STAMP_TOLERANCE_S,
                       max_gap_s: float | None = None) -> EgoHistory:
    """build_history over states already finite and in stamp order (an OdometryBuffer's:
    checking and sorting its few hundred states again for every frame is most of the cost)."""
    if not (math.isfinite(step_s) and step_s > 0):
        raise ValueError(f'history step_s must be a positive number, got {step_s!r}')
    if steps < 1:
        raise ValueError(f'history steps must be >= 1, got {steps!r}')
    if not math.isfinite(stamp):
        raise ValueError(f'history stamp must be finite, got {stamp!r}')
    if not usable:
        raise ValueError('no odometry: cannot build the ego history')
    newest = usable[-1].stamp
    if stamp > newest + tolerance_s:
        raise ValueError(f'frame stamp {stamp:.3f} is {stamp - newest:.3f} s after the newest '
                         f'odometry ({newest:.3f}); wait for odometry or skip the frame')
    # Only the window (and the state just before it, to interpolate from) matters.
    window_start = stamp - (steps - 1) * step_s
    all_stamps = [s.stamp for s in usable]
    first = max(bisect.bisect_right(all_stamps, window_start) - 1, 0)
    usable = usable[first:]
    stamps = all_stamps[first:]
    yaws = _unwrapped_yaws(usable)
    times: list[float] = []
    speeds: list[float] = []
    rates: list[float] = []
    sample_yaws: list[float] = []
    complete = True
    for k in range(steps - 1, -1, -1):
        t = stamp - k * step_s
        sample = _interpolate(usable, stamps, yaws, t, tolerance_s=tolerance_s,
                              max_gap_s=max_gap_s)
        if sample is None:
            complete = False
            continue
        speed, rate, yaw = sample
        times.append(-k * step_s if k else 0.0)  # never -0.0 (it would print as '-0')
        speeds.append(speed)
        rates.append(rate)
        sample_yaws.append(yaw)
    yaw_ref = sample_yaws[-1] if sample_yaws else 0.0
    return EgoHistory(
        times=tuple(times),
        speeds=tuple(speeds),
        curvatures=tuple(curvature_of(v, r, min_speed_mps) for v, r in zip(speeds, rates,
                                                                             strict=True)),
        complete=complete,
        yaw_rates=tuple(rates),
        yaws=tuple(y - yaw_ref for y in sample_yaws),
    )


def _interpolate(states: Sequence[EgoState], stamps: Sequence[float], yaws: Sequence[float],
                 t: float, *, tolerance_s: float,
                 max_gap_s: float | None) -> tuple[float, float, float] | None:
    """(speed, yaw_rate, yaw) at t, or None where odometry does not cover t."""
    if t < stamps[0]:
        return None
    if t >= stamps[-1]:  # at or just after the newest state (within the tolerance)
        last = states[-1]
        return last.speed, last.yaw_rate, yaws[-1]
    j = bisect.bisect_right(stamps, t)  # stamps[j-1] <= t < stamps[j]
    i = j - 1
    t0, t1 = stamps[i], stamps[j]
    if max_gap_s is not None and t1 - t0 > max_gap_s and t - t0 > tolerance_s \
            and t1 - t > tolerance_s:
        return None
    w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
    a, b = states[i], states[j]
    return (a.speed + w * (b.speed - a.speed),
            a.yaw_rate + w * (b.yaw_rate - a.yaw_rate),
            yaws[i] + w * (yaws[j] - yaws[i]))


class OdometryBuffer:
    """The last duration_s seconds of odometry, sorted by stamp, for the planner node.

    Out-of-order states are inserted in place; a state with the stamp of one already held
    replaces it; non-finite states are rejected (add() returns False) and lose nothing held.
    """

    def __init__(self, duration_s: float = 30.0) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f'odometry buffer duration_s must be positive, got {duration_s!r}')
        self.duration_s = float(duration_s)
        self._stamps: list[float] = []
        self._states: list[EgoState] = []

    def __len__(self) -> int:
        return len(self._states)

    def add(self, state: EgoState) -> bool:
        """Insert a state; False (and nothing changes) when it is non-finite or too old."""
        if not _finite_state(state):
            return False
        if self._stamps and state.stamp < self._stamps[-1] - self.duration_s:
            return False
        i = bisect.bisect_left(self._stamps, state.stamp)
        if i < len(self._stamps) and self._stamps[i] == state.stamp:
            self._states[i] = state
        else:
            self._stamps.insert(i, state.stamp)
            self._states.insert(i, state)
        self._trim()
        return True

    def extend(self, states: Iterable[EgoState]) -> int:
        """Add many; returns how many were accepted."""
        return sum(self.add(s) for s in states)

    def _trim(self) -> None:
        cutoff = self._stamps[-1] - self.duration_s
        k = bisect.bisect_left(self._stamps, cutoff)
        if k:
            del self._stamps[:k]
            del self._states[:k]

    def reset(self) -> None:
        """Forget everything (time jumped back: a bag restarted, sim time reset)."""
        self._stamps.clear()
        self._states.clear()

    @property
    def earliest_stamp(self) -> float | None:
        return self._stamps[0] if self._stamps else None

    @property
    def latest_stamp(self) -> float | None:
        return self._stamps[-1] if self._stamps else None

    def covers(self, stamp: float, tolerance_s: float = STAMP_TOLERANCE_S) -> bool:
        """Whether odometry has reached the stamp (the newest state is at most tolerance_s
        before it), so that build_history will not raise for it."""
        return bool(self._stamps) and stamp <= self._stamps[-1] + tolerance_s

    def states(self) -> tuple[EgoState, ...]:
        """The held states, oldest first."""
        return tuple(self._states)

    def history(self, stamp: float, step_s: float = 1.0, steps: int = 5,
                min_speed_mps: float = 0.3, **kwargs: float | None) -> EgoHistory:
        """build_history over the held states (only those of the window are read; they are
        finite and in stamp order already, see add)."""
        first = max(bisect.bisect_right(self._stamps, stamp - (steps - 1) * step_s) - 1, 0)
        return _history_of_sorted(self._states[first:], stamp, step_s, steps, min_speed_mps,
                                  **kwargs)  # type: ignore[arg-type]
