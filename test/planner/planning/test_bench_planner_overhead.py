"""The overhead benchmark still runs and prints its table (a few frames only)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def test_benchmark_runs_and_prints_every_step(repo_root: Path) -> None:
    script = repo_root / 'bench' / 'bench_planner_overhead.py'
    out = subprocess.run([sys.executable, str(script), '--frames', '5'], check=True,
                         capture_output=True, text=True, timeout=120).stdout
    rows = {line.split('|')[1].strip(): line for line in out.splitlines()
            if line.startswith('| ') and not line.startswith('| step')}
    assert set(rows) == {'history (30 s buffer)', 'prompt', 'generate', 'parse', 'integrate',
                         'fuse', 'total'}
    for line in rows.values():
        cells = [c.strip() for c in line.strip('|').split('|')[1:]]
        assert len(cells) == 5  # cot-sc sigma, cot-sc robust, zero-shot, openemma, lightemma
        for cell in cells:
            median, p90 = (float(v) for v in cell.split('/'))
            assert 0.0 <= median <= p90
