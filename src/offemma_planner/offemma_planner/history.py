"""Ego history: (speed m/s, curvature 1/m) at a fixed step before the frame's stamp.

Stub of the interface; the foundation issue fills in build_history.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EgoHistory:
    """Samples oldest first; the last one is at the frame's stamp.

    speeds m/s, curvatures 1/m, times s relative to the stamp (e.g. -4, -3, ..., 0).
    complete is False when odometry did not cover the whole window (then the missing
    oldest samples are absent, never invented).
    """

    times: tuple[float, ...]
    speeds: tuple[float, ...]
    curvatures: tuple[float, ...]
    complete: bool
