"""The one error type of a bad command line or input file, for offemma-graph and the replay.

A ValueError, so that the checks below the CLIs (PlannerConfig, parse_set) can raise it and
each CLI reports it in one line with exit status 2, nothing written.
"""

from __future__ import annotations


class UsageError(ValueError):
    """Bad options or inputs; the message says what is wrong."""
