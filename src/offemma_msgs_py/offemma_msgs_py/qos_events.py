"""Incompatible-QoS events of a node's subscriptions, counted for /diagnostics.

A publisher whose QoS a subscription cannot match (a reliable reader and a best-effort
camera driver, say) delivers nothing and says so only in a log line; both nodes count each
such event by topic and report it as a WARN status naming the topic and the policy.
The counting is plain Python; `callbacks` builds the rclpy event handlers around it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from .diagnostics import OK, WARN


class IncompatibleQos:
    """Incompatible-QoS events by topic: how many, and the policy of the last one."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._events: dict[str, tuple[int, str]] = {}

    def add(self, topic: str, total_count: int, policy: str) -> None:
        """An event of `topic`'s subscription: total_count as rmw counts it, the policy that
        did not match (RELIABILITY, DURABILITY, ...)."""
        with self._lock:
            seen = self._events.get(topic, (0, ''))[0]
            self._events[topic] = (max(seen + 1, int(total_count)), policy)

    def total(self) -> int:
        with self._lock:
            return sum(count for count, _ in self._events.values())

    def status(self, name: str, hardware_id: str) -> dict[str, Any]:
        """OK while none happened; WARN naming each topic, its policy and count."""
        with self._lock:
            events = dict(self._events)
        values: dict[str, Any] = {'incompatible_qos_events': sum(c for c, _ in events.values())}
        values.update({f'incompatible_qos {topic}': f'{policy} ({count})'
                       for topic, (count, policy) in sorted(events.items())})
        if not events:
            return {'name': name, 'level': OK, 'message': 'no incompatible QoS',
                    'hardware_id': hardware_id, 'values': values}
        what = '; '.join(f'{topic}: {policy}' for topic, (_, policy) in sorted(events.items()))
        return {'name': name, 'level': WARN,
                'message': f'a publisher offers incompatible QoS: {what}'[:200],
                'hardware_id': hardware_id, 'values': values}

    def callbacks(self, topic: str, matched: Callable[[Any], None] | None = None) -> Any:
        """rclpy SubscriptionEventCallbacks counting `topic`'s incompatible-QoS events (and
        calling `matched` when a publisher matches or leaves)."""
        from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: PLC0415 - nodes only
        from rclpy.qos import qos_policy_name_from_kind  # noqa: PLC0415 - nodes only

        def on_incompatible(info: Any) -> None:
            self.add(topic, int(info.total_count),
                     str(qos_policy_name_from_kind(info.last_policy_kind)))
        return SubscriptionEventCallbacks(incompatible_qos=on_incompatible, matched=matched)
