"""Conversions between builtin_interfaces/Time-like objects and float seconds."""

from __future__ import annotations

from typing import Any


def stamp_to_sec(stamp: Any) -> float:
    """Seconds from any object with `sec` and `nanosec` (rclpy or rosbags Time)."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def sec_to_sec_nanosec(seconds: float) -> tuple[int, int]:
    """Split float seconds into (sec, nanosec) with nanosec in [0, 1e9)."""
    total_ns = round(seconds * 1e9)
    sec, nanosec = divmod(total_ns, 1_000_000_000)
    return int(sec), int(nanosec)


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds, exact, for keys and comparisons."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
