"""What the benches that time our commands as a user types them share: the command of an
installed tool, an environment in a DDS domain of its own, and a table row of a spread."""

from __future__ import annotations

import os
import random
import statistics
import sys
from pathlib import Path


def tool(name: str, module: str) -> list[str]:
    """The venv's console script `name`, else `python -m module`."""
    script = Path(sys.executable).with_name(name)
    return [str(script)] if script.exists() else [sys.executable, '-m', module]


def own_domain_environment() -> dict[str, str]:
    """This environment in a ROS_DOMAIN_ID of its own (random 101-200 unless set) with
    localhost discovery, so that a bench never talks to a running graph."""
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(random.randint(101, 200)))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def spread_row(name: str, values: list[float]) -> str:
    """`| name | median | min | max |` of the runs."""
    return (f'| {name} | {statistics.median(values):.2f} | {min(values):.2f} | '
            f'{max(values):.2f} |')
