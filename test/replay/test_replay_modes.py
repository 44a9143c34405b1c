"""Rate mode into an external graph, and a matrix run, through the real graph processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.replay.graph_process import GraphProcess

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
SMALL = {'width': 320, 'height': 200}


@pytest.fixture
def external_graph(tmp_path: Path):
    """offemma-graph in namespace 'ext' (kinematic, raw image, no segment_node)."""
    graph = GraphProcess(['--params', str(REPO / 'config' / 'offemma.params.yaml'),
                          '--use-sim-time', '--namespace', 'ext', '--backend', 'kinematic',
                          '--no-segment', '--set', 'planner_node:visual_prompt=raw'],
                         tmp_path / 'external-graph.log')
    graph.start()
    try:
        graph.wait_ready(120)
        yield graph
    finally:
        graph.stop()


def test_rate_mode_into_an_external_graph(tmp_path: Path, external_graph: GraphProcess):
    bag = make_bag(tmp_path / 'arc', BagSpec(fmt='mcap', frames=8, rate_hz=5.0, drive='arc',
                                             **SMALL)).path
    out = tmp_path / 'out'
    started = time.monotonic()
    result = subprocess.run(
        [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--out', str(out),
         '--external-graph', '--namespace', 'ext', '--mode', 'rate', '--rate-factor', '1.0',
         '--timeout', '10', '--no-progress'],
        capture_output=True, text=True, timeout=180, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((out / 'report.json').read_text())
    assert report['frames_total'] == 8          # every frame counted, planned or not
    assert report['frames_ok'] >= 6
    assert report['l2_avg'] < 0.02
    assert report['backend'] == 'kinematic'
    assert report['configuration']['mode'] == 'rate'
    # the bag's frames span 1.4 s: rate mode takes real time, not "as fast as possible"
    assert report['replay_s'] >= 1.2
    assert time.monotonic() - started < 120
    assert not (out / 'graph.log').exists()    # nothing started by the replay


def replay_matrix(bag: Path, matrix: Path, out: Path) -> subprocess.CompletedProcess[str]:
    """offemma-replay BAG --matrix MATRIX --out OUT, which must succeed."""
    result = subprocess.run(
        [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--matrix', str(matrix),
         '--out', str(out), '--no-progress', '--timeout', '30'],
        capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def test_matrix_rows_reach_the_graph(tmp_path: Path):
    bag = make_bag(tmp_path / 'arc.bag', BagSpec(fmt='ros1', frames=3, rate_hz=5.0,
                                                 **SMALL)).path
    matrix = tmp_path / 'matrix.yaml'
    matrix.write_text('common: {backend: kinematic}\n'
                      'rows:\n'
                      '  - {name: zs, method: zero-shot, vp: off}\n'
                      '  - {name: offemma, method: cot-sc, vp: on, samples: 3}\n')
    out = tmp_path / 'out'
    result = replay_matrix(bag, matrix, out)
    rows = [line for line in result.stdout.splitlines() if '| kinematic |' in line]
    assert len(rows) == 2
    assert rows[0].startswith('| Zero-shot | kinematic |') and '| raw |' in rows[0]
    assert rows[1].startswith('| COT-SC | kinematic |') and '| overlay |' in rows[1]
    assert '| ✓ | ✓ |' in result.stdout                  # Table 3 layout
    for name, method, samples in (('zs', 'zero-shot', 1), ('offemma', 'cot-sc', 3)):
        report = json.loads((out / name / 'report.json').read_text())
        assert report['method'] == method            # from the planner's own records
        assert report['frames_total'] == 3 and report['failures'] == 0
        frames = [json.loads(line) for line in (out / name / 'frames.jsonl').open()]
        assert {f['samples'] for f in frames} == {samples}
    assert (out / 'matrix.md').exists()
    assert set(json.loads((out / 'matrix.json').read_text())['rows']) == {'zs', 'offemma'}
    assert (out / 'graph.log').read_text().count('$ ') == 2   # rows of other graphs


def test_matrix_rows_of_one_graph_share_it_and_score_alike(tmp_path: Path):
    """Rows whose graph is the same (here: the same settings under two names) run on one
    graph, the second as a new run on it, and score exactly as the first."""
    bag = make_bag(tmp_path / 'arc.bag', BagSpec(fmt='ros1', frames=4, rate_hz=5.0,
                                                 **SMALL)).path
    matrix = tmp_path / 'matrix.yaml'
    matrix.write_text('common: {backend: kinematic, vp: on, samples: 2}\n'
                      'rows:\n  - {name: first}\n  - {name: again}\n')
    out = tmp_path / 'out'
    replay_matrix(bag, matrix, out)
    assert (out / 'graph.log').read_text().count('$ ') == 1
    keys = ('index', 'stamp', 'status', 'failure', 'l2', 'l2_avg', 'pred')
    first, again = ([{k: f.get(k) for k in keys}
                     for f in map(json.loads, (out / name / 'frames.jsonl').open())]
                    for name in ('first', 'again'))
    assert len(first) == 4 and all(f['status'] == 'ok' for f in first)
    assert again == first


def test_a_graph_that_dies_stops_the_replay_with_the_frames_kept(tmp_path: Path):
    import re

    bag = make_bag(tmp_path / 'long', BagSpec(fmt='mcap', frames=60, rate_hz=10.0,
                                              **SMALL)).path
    out = tmp_path / 'out'
    proc = subprocess.Popen(
        [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--out', str(out),
         '--backend', 'kinematic', '--vp', 'off', '--no-progress', '--timeout', '60'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and killed is None:
            frames = out / 'frames.jsonl'
            if frames.exists() and frames.read_text().count('\n') >= 2:
                pid = re.search(r'started planner_node \(pid (\d+)\)',
                                (out / 'graph.log').read_text())
                assert pid
                killed = int(pid.group(1))
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        started = time.monotonic()
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert killed is not None
    assert proc.returncode == 1, err[-2000:]
    assert time.monotonic() - started < 30          # not 60 s per remaining frame
    assert 'offemma-graph exited' in err
    report = json.loads((out / 'report.json').read_text())
    assert 'offemma-graph exited' in report['error']
    assert 2 <= report['frames_total'] < 60


def test_frames_that_time_out_are_failures_not_skipped(tmp_path: Path):
    bag = make_bag(tmp_path / 'arc', BagSpec(fmt='mcap', frames=4, rate_hz=5.0,
                                             **SMALL)).path
    out = tmp_path / 'out'
    result = subprocess.run(
        [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--out', str(out),
         '--backend', 'kinematic', '--vp', 'off', '--no-progress', '--timeout', '0.000001'],
        capture_output=True, text=True, timeout=180, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((out / 'report.json').read_text())
    assert report['frames_total'] == 4 and report['frames_scored'] == 4
    assert report['timeouts'] == 4 and report['failures'] == 4
    assert report['failure_rate'] == 1.0
    assert report['l2_avg'] is None
