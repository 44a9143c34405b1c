"""Evaluation at scale, end to end through the real graph: frames in flight give the scores
of a serial run, and shards merged give the report of one run.

One s-curve bag (its changing curvature gives every frame its own, non-zero L2, so a frame
planned on the wrong history or scored against the wrong truth shows); the kinematic
backend answers from the ego history alone, so history taken from later odometry would
change its plans.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.evaluation.report import read_frames
from offemma_planner.replay.cli import REPLAY_GRAPH_SETS
from offemma_planner.replay.graph_process import GraphProcess

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
NS = 'scale'
EXTERNAL = ('--external-graph', '--namespace', NS)  # raw_graph's graph
SCORE_KEYS = ('index', 'stamp', 'status', 'failure', 'l2', 'l2_mean', 'l2_avg', 'l2_mean_avg',
              'pred')
FRAMES = 9


def replay(bag: Path, out: Path, *extra: str) -> dict[str, Any]:
    cmd = [sys.executable, '-m', 'offemma_planner.replay.cli', str(bag), '--out', str(out),
           '--no-progress', '--timeout', '30', '--startup-timeout', '120',
           '--record-images', 'none', *extra]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    report: dict[str, Any] = json.loads((out / 'report.json').read_text())
    return report


def scores(out: Path) -> list[dict[str, Any]]:
    return [{key: record[key] for key in SCORE_KEYS} for record in read_frames(out /
                                                                                'frames.jsonl')]


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_bag(tmp_path_factory.mktemp('scale') / 'scurve.bag',
                    BagSpec(fmt='ros1', frames=FRAMES, rate_hz=4.0, drive='s-curve',
                            curvature=0.12, period_s=6.0, compression='lz4', width=240,
                            height=150)).path


@contextlib.contextmanager
def raw_graph(log_dir: Path) -> Iterator[None]:
    """A graph of the planner only (raw image, up to 8 frames at once) to replay into with
    --external-graph; stopped before a replay starts a graph of its own (one graph a ROS
    domain). Set as the replay sets its own graph (the Path in
    the vehicle frame): an odometry-frame Path read back differs from it by rounding."""
    graph = GraphProcess(['--params', str(REPO / 'config' / 'offemma.params.yaml'),
                          '--use-sim-time', '--namespace', NS, '--backend', 'kinematic',
                          '--no-segment', '--set', 'planner_node:visual_prompt=raw',
                          '--set', 'planner_node:max_in_flight=8',
                          '--set', 'planner_node:history.wait_s=10.0',
                          *(arg for item in REPLAY_GRAPH_SETS for arg in ('--set', item))],
                         log_dir / 'graph.log')
    graph.start()
    try:
        graph.wait_ready(120)
        yield
    finally:
        graph.stop()


@pytest.fixture(scope='module')
def serial(bag: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """K = 1, the segment node in the loop, every reply recorded."""
    out = tmp_path_factory.mktemp('serial') / 'out'
    replay(bag, out, '--backend', 'kinematic', '--vp', 'on',
           '--set', f'planner_node:record.path={out.parent / "replies.jsonl"}')
    return out


def test_frames_in_flight_score_as_a_serial_run(bag: Path, serial: Path,
                                                tmp_path: Path) -> None:
    baseline = scores(serial)
    assert [s['index'] for s in baseline] == list(range(FRAMES))
    assert all(s['status'] == 'ok' for s in baseline)
    assert len({round(s['l2_avg'], 6) for s in baseline}) > FRAMES // 2  # frames differ
    # the kinematic backend at K = 8 (raw image, no segment node): each frame's history
    # from the odometry up to its own stamp, although later odometry was already sent.
    # First, while the shared graph has heard no other run's /clock: a replay that starts
    # its own graph publishes /clock in this domain too, and the shared graph would take
    # this run's first frames for stragglers of that run.
    with raw_graph(tmp_path):
        replay(bag, tmp_path / 'k8-kinematic', *EXTERNAL, '--in-flight', '8')
    assert scores(tmp_path / 'k8-kinematic') == baseline
    # the recorded replies at K = 8: same frames.jsonl scores, in frame order
    recorded = replay(bag, tmp_path / 'k8-recorded', '--backend', 'recorded', '--vp', 'on',
                      '--in-flight', '8',
                      '--set', f'planner_node:recorded.path={serial.parent / "replies.jsonl"}')
    assert recorded['backend'] == 'recorded'
    assert scores(tmp_path / 'k8-recorded') == baseline


def test_three_shards_merged_report_as_one_run(bag: Path, serial: Path, tmp_path: Path) -> None:
    whole = json.loads((serial / 'report.json').read_text())
    shards = []
    for i in range(3):
        out = tmp_path / f'shard{i}'
        # each shard its own graph, as each task of a batch job has (a graph reused across
        # shards sees time jump back and drops the next shard's first inputs as stragglers)
        report = replay(bag, out, '--backend', 'kinematic', '--vp', 'off', '--in-flight', '2',
                        '--shard', f'{i}/3')
        assert report['frames_total'] == FRAMES // 3
        shards.append(out)
    result = subprocess.run([sys.executable, '-m', 'offemma_planner.replay.cli', '--merge',
                             str(tmp_path / 'merged'), *map(str, shards)],
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    merged = json.loads((tmp_path / 'merged' / 'report.json').read_text())
    metrics = [key for key in whole if key.startswith(('l2', 'frames_', 'fail', 'parse',
                                                       'timeouts', 'no_gt'))
               and key not in ('frames_this_run',)]
    assert {key: merged[key] for key in metrics} == {key: whole[key] for key in metrics}
    assert merged['frames_total'] == FRAMES
    assert scores(tmp_path / 'merged') == scores(serial)
    assert 'COT-SC' in result.stdout  # the merged table is printed
