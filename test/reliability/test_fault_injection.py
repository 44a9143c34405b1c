"""Fault injection (issue 8): real processes, real DDS, real bags with broken frames.

Bounded in time: every process is started with a timeout and killed at the end, and the bags
are small (240x150, a few frames).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _console(name: str, module: str) -> list[str]:
    script = Path(sys.executable).with_name(name)
    return [str(script)] if script.exists() else [sys.executable, '-m', module]


def test_segment_node_refuses_a_parameter_it_does_not_have() -> None:
    cmd = [*_console('segment_node', 'offemma_segment.segment_node'), '--ros-args',
           '-p', 'stage2.clusterz:=3', '-p', 'use_sim_time:=true']
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    out = result.stdout + result.stderr
    assert result.returncode == 1, out
    assert 'cannot start' in out and 'has no parameter(s) stage2.clusterz' in out, out
    assert 'use_sim_time' not in out.split('has no parameter(s)')[1].split('(')[0]
