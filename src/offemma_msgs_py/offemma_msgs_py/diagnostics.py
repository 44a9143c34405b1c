"""diagnostic_msgs/DiagnosticArray from plain values (diagnostic_updater has no wheel)."""

from __future__ import annotations

from typing import Any

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR', STALE: 'STALE'}


def make_diagnostic_array(stamp: Any, statuses: list[dict[str, Any]]) -> Any:
    """A DiagnosticArray; each status is a dict with name, level, message, hardware_id, values."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: PLC0415 - nodes only

    array = DiagnosticArray()
    array.header.stamp = stamp
    for status in statuses:
        entry = DiagnosticStatus()
        entry.name = str(status['name'])
        entry.level = bytes([int(status.get('level', OK))])
        entry.message = str(status.get('message', ''))
        entry.hardware_id = str(status.get('hardware_id', ''))
        entry.values = [KeyValue(key=str(k), value=str(v))
                        for k, v in status.get('values', {}).items()]
        array.status.append(entry)
    return array
