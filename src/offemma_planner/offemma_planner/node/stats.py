"""planner_node's diagnostics bookkeeping, ROS-free: what happened to each frame and input.

The node feeds a NodeStats as frames are received, skipped, planned or fail, and publishes
snapshot().values as the planner status's diagnostic values. Not thread-safe by itself:
the node updates and reads it under its own lock.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_planner.planning.planner import Planner, PlanResult

#: Diagnostic value name -> counter name, in the order they are published.
COUNTER_KEYS = (
    ('frames_received', 'frames_received'),
    ('frames_planned', 'planned'),
    ('frames_failed', 'failed'),
    ('frames_skipped', 'skipped'),
    ('backend_errors', 'backend_errors'),
    ('plan_exceptions', 'plan_exceptions'),
    ('time_jumps', 'time_jumps'),
    ('frames_stale', 'stale'),
    ('discarded_after_time_jump', 'discarded_after_time_jump'),
    ('stragglers_dropped', 'stragglers_dropped'),
    ('odometry_rejected', 'odometry_rejected'),
    ('images_undecodable', 'images_undecodable'),
)


@dataclass(frozen=True)
class StatsSnapshot:
    """The counters at one moment, with the last frame's latency and failure."""

    counts: dict[str, int]
    skip_reasons: dict[str, int]
    parse_failure_rate: float
    last_latency_ms: float | None
    last_failure: str | None
    last_frame_failed: bool

    def values(self) -> dict[str, Any]:
        """The diagnostic values these counters publish (names as in docs/nodes.md)."""
        values: dict[str, Any] = {
            'last_latency_ms': '' if self.last_latency_ms is None
            else f'{self.last_latency_ms:.1f}',
            'parse_failure_rate': f'{self.parse_failure_rate:.3f}'}
        values.update({key: self.counts.get(name, 0) for key, name in COUNTER_KEYS})
        values['last_failure'] = self.last_failure or ''
        values.update({f'skipped_{reason}': n
                       for reason, n in sorted(self.skip_reasons.items())})
        return values

    def planner_status(self, name: str, planner: Planner, busy_s: float) -> dict[str, Any]:
        """The planner's diagnostic status: WARN while the last frame failed; what it runs,
        these counters, and for how long the frame in hand has been planned (0: idle)."""
        config = planner.config
        values = {'backend': planner.backend.name, 'model': planner.backend.model,
                  'method': config.method, 'samples': planner.samples,
                  'visual_prompt': config.visual_prompt, **self.values(),
                  'planning_for_s': f'{busy_s:.1f}'}
        message = (f'last frame failed: {self.last_failure}' if self.last_frame_failed
                   else 'planning' if busy_s else 'idle')
        return {'name': name, 'level': WARN if self.last_frame_failed else OK,
                'message': message[:200], 'hardware_id': planner.backend.name,
                'values': values}


@dataclass
class NodeStats:
    """Counters of frames and inputs, and what the last planned or failed frame left."""

    counts: Counter[str] = field(default_factory=Counter)
    skip_reasons: Counter[str] = field(default_factory=Counter)
    chains_total: int = 0
    chains_failed: int = 0
    last_latency_ms: float | None = None
    last_failure: str | None = None
    last_ok: bool | None = None      # None: no frame planned or failed yet

    def count(self, name: str) -> None:
        """One more of an event that has no other bookkeeping (frames_received, stale, ...)."""
        self.counts[name] += 1

    def skipped(self, reason: str) -> None:
        self.counts['skipped'] += 1
        self.skip_reasons[reason] += 1

    def failed(self, failure: str) -> None:
        """A frame that failed before or without a plan (a bad image, a backend error)."""
        self.counts['failed'] += 1
        if failure.startswith('backend_error'):
            self.counts['backend_errors'] += 1
        self.last_failure, self.last_ok = failure, False

    def planned(self, result: PlanResult, latency_ms: float) -> None:
        """A frame the planner answered, with or without a trajectory."""
        self.last_latency_ms = latency_ms
        self.chains_total += len(result.chains)
        self.chains_failed += sum(1 for c in result.chains if c.failure)
        if result.ok:
            self.counts['planned'] += 1
            self.last_failure, self.last_ok = result.failure, True
        else:
            self.failed(str(result.failure))
            self.last_failure = result.failure

    def snapshot(self) -> StatsSnapshot:
        rate = self.chains_failed / self.chains_total if self.chains_total else 0.0
        return StatsSnapshot(counts=dict(self.counts), skip_reasons=dict(self.skip_reasons),
                             parse_failure_rate=rate, last_latency_ms=self.last_latency_ms,
                             last_failure=self.last_failure,
                             last_frame_failed=self.last_ok is False)


def input_status(name: str, hardware_id: str, age_s: float | None, newest_stamp: float | None,
                 ages: tuple[float, float]) -> dict[str, Any]:
    """An input's diagnostic status from the wall time since its last message (None: never);
    ages: the WARN age and the input timeout (s; 0: never lost). OK, WARN or ERROR only
    (STALE is the level a diagnostics aggregator gives a status that stopped coming)."""
    warn_s, timeout_s = ages
    if age_s is None:
        level, message = WARN, 'no message received yet'
    elif timeout_s > 0 and age_s > timeout_s:
        level, message = ERROR, f'lost: no message for {age_s:.1f} s'
    elif age_s > warn_s:
        level, message = WARN, f'last message {age_s:.1f} s ago'
    else:
        level, message = OK, 'receiving'
    return {'name': name, 'level': level, 'message': message, 'hardware_id': hardware_id,
            'values': {'age_s': 'never' if age_s is None else f'{age_s:.3f}',
                       'newest_stamp': '' if newest_stamp is None else f'{newest_stamp:.3f}'}}
