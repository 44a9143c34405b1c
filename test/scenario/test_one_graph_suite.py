"""A suite runs its cases on one graph, each case a new run (replay/graph_runs.py): every
case scores exactly as its bag replayed alone on a fresh graph, on suites of all three
scene types, with the segment node, oracle labels and the guard's memory in the loop (the
state a case could leak into the next)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.scenario.cli import main as scenario_main

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SCORE_KEYS = ('index', 'stamp', 'status', 'failure', 'l2', 'l2_mean', 'l2_avg', 'l2_mean_avg',
              'pred')
# the guard stops on the obstacle, the memory and the segment node's oracle input in use
SETTINGS = ('--backend', 'kinematic', '--oracle-labels', '--set',
            'planner_node:guard.mode=stop', '--record-images', 'off', '--timeout', '30',
            '--startup-timeout', '120', '--samples', '2')


def replay(*args: str) -> subprocess.CompletedProcess[str]:
    result = subprocess.run([sys.executable, '-m', 'offemma_planner.replay.cli', *args,
                             *SETTINGS, '--no-progress'],
                            capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


def scores(out: Path) -> list[dict]:
    return [{key: record.get(key) for key in SCORE_KEYS}
            for record in map(json.loads, (out / 'frames.jsonl').read_text().splitlines())]


@pytest.fixture(scope='module')
def three_types(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two cases of each type from spans of one drive, and each case once more right after
    itself (the same bag under another id): time then jumps back by the case's length, so
    that its first frames lie nearer the end of the run before than the new /clock, and a
    graph telling runs apart by time would drop them as that run's stragglers."""
    root = tmp_path_factory.mktemp('one_graph')
    bag = make_bag(root / 'drive.bag', BagSpec(fmt='ros1', frames=24, rate_hz=5.0,
                                               compression='lz4', width=320, height=200,
                                               seed=5)).path
    assert scenario_main(['build', str(root / 'suite'), '--from', str(bag),
                          '--cases-per-type', '2', '--frames', '6', '--seed', '4']) == 0
    manifest = root / 'suite' / 'manifest.yaml'
    data = yaml.safe_load(manifest.read_text())
    again = []
    for case in data['cases']:
        copy = {**case, 'case_id': case['case_id'] + '_again',
                'bag': case['case_id'] + '_again.bag'}
        shutil.copy(manifest.parent / case['bag'], manifest.parent / copy['bag'])
        again += [case, copy]
    data['cases'] = again
    manifest.write_text(yaml.safe_dump(data, sort_keys=False))
    return manifest


def test_every_case_scores_as_on_a_fresh_graph(three_types: Path, tmp_path: Path) -> None:
    out = tmp_path / 'suite'
    replay('--suite', str(three_types), '--out', str(out))
    log = (out / 'graph.log').read_text()
    assert log.count('$ ') == 1, log[:2000]   # one offemma-graph for the whole suite
    cases = yaml.safe_load(three_types.read_text())['cases']
    assert {c['scene_type'] for c in cases} == {'static', 'dynamic', 'sudden'}
    for case in cases:
        assert not (out / 'cases' / case['case_id'] / 'graph.log').exists()
        suite_scores = scores(out / 'cases' / case['case_id'])
        assert len(suite_scores) == case['frames']
        assert all(s['failure'] != 'timeout' for s in suite_scores), suite_scores
        if case['case_id'].endswith('_again'):   # the same bag as the case before
            assert suite_scores == scores(out / 'cases' / case['case_id'][:-6])
            continue
        alone = tmp_path / 'alone' / case['case_id']
        replay(str(three_types.parent / case['bag']), '--out', str(alone))
        assert suite_scores == scores(alone), case['case_id']
