"""The share of CPU time the hypervisor gave to other guests while a benchmark ran.

On a shared virtual machine another guest can take a quarter of the cores' time for minutes
(the "steal" column of /proc/stat), which moves a throughput figure more than most code
changes do; the benchmarks print it beside their figures. Linux only: None elsewhere.
"""

from __future__ import annotations

from pathlib import Path

_STAT = Path('/proc/stat')
_STEAL = 7   # user nice system idle iowait irq softirq steal


def cpu_times() -> list[int] | None:
    """The machine's cumulative CPU times (all cores, clock ticks), None off Linux."""
    try:
        first = _STAT.read_text().split('\n', 1)[0].split()
    except OSError:
        return None
    return [int(value) for value in first[1:_STEAL + 2]]


def stolen_percent(before: list[int] | None, after: list[int] | None) -> float | None:
    """Percent of the CPU time between two cpu_times() readings that went to other guests."""
    if before is None or after is None:
        return None
    spent = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(spent)
    return 100.0 * spent[_STEAL] / total if total > 0 else None


def format_stolen(percent: float | None) -> str:
    return 'n/a' if percent is None else f'{percent:.0f}'


__all__ = ['cpu_times', 'format_stolen', 'stolen_percent']
