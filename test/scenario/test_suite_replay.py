"""offemma-replay --suite through the real graph: the kinematic backend ignores obstacles, so it
fails every case on its own constant-curvature path and passes every case 5 m to the side; a
recorded backend whose replies swerve around or stop (feasibly) before the obstacle succeeds,
and one that halts at once from speed is infeasible."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from offemma_planner.scenario.cli import main as scenario_main

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SWERVE = '[(3, -0.3), (3, 0), (3, 0.05), (3, 0.05), (3, 0.05)]'   # to the right, off the arc
STOP = '[(0.5, 0), (0, 0), (0, 0), (0, 0), (0, 0)]'   # 3 -> 0.5 m/s in 1 s: 2.5 m/s^2
HALT = '[(0, 0), (0, 0), (0, 0), (0, 0), (0, 0)]'     # 3 -> 0 m/s in 1 s: infeasible


def replay(*args: str, timeout: float = 400) -> subprocess.CompletedProcess[str]:
    script = Path(sys.executable).with_name('offemma-replay')
    cmd = [str(script) if script.exists() else sys.executable, *(
        [] if script.exists() else ['-m', 'offemma_planner.replay.cli']), *args,
        '--no-progress', '--timeout', '30', '--startup-timeout', '120', '--vp', 'off',
        '--record-images', 'off', '--samples', '1']
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def merged(out: Path, *suites: Path) -> Path:
    """One manifest with the cases of several suites (ids and bags made unique)."""
    out.mkdir()
    head, lines = None, []
    for suite in suites:
        data = yaml.safe_load((suite / 'manifest.yaml').read_text())
        head = head or data
        for case in data['cases']:
            case['case_id'] = f'{case["case_id"]}_{suite.name}'
            shutil.copy(suite / case['bag'], out / f'{case["case_id"]}.bag')
            case['bag'] = f'{case["case_id"]}.bag'
            lines.append(case)
    head['cases'] = lines
    text = yaml.safe_dump({k: v for k, v in head.items() if k != 'cases'}, sort_keys=False)
    text += 'cases:\n' + ''.join(
        '- ' + yaml.safe_dump(c, sort_keys=False, default_flow_style=True,
                              width=1 << 20).strip() + '\n' for c in lines)
    (out / 'manifest.yaml').write_text(text)
    return out / 'manifest.yaml'


@pytest.fixture(scope='module')
def static_suites(tmp_path_factory: pytest.TempPathFactory, source_bag: Path
                  ) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp('static')
    for name, offset in (('on_path', '0'), ('side', '5')):
        assert scenario_main(['build', str(root / name), '--from', str(source_bag),
                              '--types', 'static', '--cases-per-type', '1', '--frames', '4',
                              '--warmup', '0', '--lateral-offset', offset, '--seed', '11']) == 0
    return root / 'on_path', root / 'side'


@pytest.fixture(scope='module')
def kinematic_run(static_suites: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory
                  ) -> tuple[Path, Path, Path]:
    """A case on the path and one 5 m to the side, replayed with the kinematic backend, its
    replies recorded: (suite manifest, replay output, recorded replies). (Each case starts
    the graph, so two; test_builder scores more cases offline the same way.)"""
    root = tmp_path_factory.mktemp('kinematic')
    manifest = merged(root / 'both', static_suites[0], static_suites[1])
    out, replies = root / 'out', root / 'replies.jsonl'
    result = replay('--suite', str(manifest), '--backend', 'kinematic', '--out', str(out),
                    '--set', f'planner_node:record.path={replies}')
    assert result.returncode == 0, result.stderr[-3000:]
    assert '| Static Obstacle | 50.00 |' in result.stdout, result.stdout
    return manifest, out, replies


def test_kinematic_backend_fails_on_its_path_and_passes_five_metres_aside(kinematic_run):
    manifest, out, replies = kinematic_run
    report = json.loads((out / 'report.json').read_text())
    outcomes = {c['case_id']: c['succeeded'] for c in report['cases']}
    assert outcomes == {'static_000_on_path': False, 'static_000_side': True}
    rows = {r['scene_type']: r for r in report['table2']}
    assert rows['all'] == {**rows['static'], 'scene_type': 'all'}
    assert rows['all']['cases'] == 2 and rows['all']['cases_succeeded'] == 1
    assert rows['all']['frames'] == 8 and rows['all']['failure_rate'] == 0.0
    assert rows['all']['cases_steered'] == 1 and rows['all']['cases_stopped'] == 0
    assert rows['all']['blind_success_rate'] == 0.5      # the case aside is the check
    assert rows['all']['decision_l2_avg'] < 0.05  # it drives the recorded path exactly
    for case in report['cases']:
        assert (out / 'cases' / case['case_id'] / 'obstacle_birdseye.png').exists()
        on_path = case['case_id'].endswith('on_path')
        decisions = [f for f in case['frames'] if f['decision']]
        assert decisions and all(f['outcome'] == ('collision' if on_path else 'steered')
                                 for f in decisions)
    # resumable: a finished suite is not run again; without --resume it is refused
    same = ('--set', f'planner_node:record.path={replies}')
    again = replay('--suite', str(manifest), '--backend', 'kinematic', '--out', str(out),
                   '--resume', *same)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads((out / 'report.json').read_text())['table2'] == report['table2']
    refused = replay('--suite', str(manifest), '--backend', 'kinematic', '--out', str(out),
                     *same)
    assert refused.returncode == 2 and 'already holds a replay' in refused.stderr


def test_recorded_replies_that_swerve_or_stop_succeed(static_suites: tuple[Path, Path],
                                                     kinematic_run, tmp_path: Path):
    _, _, replies = kinematic_run
    lines = [json.loads(line) for line in replies.read_text().splitlines()]
    stamps = sorted({line['stamp_ns'] for line in lines})
    for line in lines:   # every other frame swerves, the others stop
        line['text'] = SWERVE if stamps.index(line['stamp_ns']) % 2 == 0 else STOP
    edited = tmp_path / 'replies.jsonl'
    edited.write_text(''.join(json.dumps(line) + '\n' for line in lines))
    out = tmp_path / 'recorded'
    result = replay('--suite', str(static_suites[0] / 'manifest.yaml'), '--backend',
                    'recorded', '--out', str(out), '--set',
                    f'planner_node:recorded.path={edited}')
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((out / 'report.json').read_text())
    assert report['backend'] == 'recorded'
    assert [c['succeeded'] for c in report['cases']] == [True], report['cases']
    assert report['table2'][-1]['success_rate'] == 1.0
    # the worst decision frame is a stop: the case is stopped, not steered
    assert report['table2'][-1]['cases_stopped'] == 1
    assert {f['outcome'] for c in report['cases'] for f in c['frames']} == {'steered',
                                                                           'stopped'}
    clearances = [f['clearance_m'] for c in report['cases'] for f in c['frames']]
    assert min(clearances) > 0.0
    for line in lines:
        line['text'] = HALT
    edited.write_text(''.join(json.dumps(line) + '\n' for line in lines))
    halted = tmp_path / 'halted'
    result = replay('--suite', str(static_suites[0] / 'manifest.yaml'), '--backend',
                    'recorded', '--out', str(halted), '--set',
                    f'planner_node:recorded.path={edited}')
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((halted / 'report.json').read_text())
    assert [c['outcome'] for c in report['cases']] == ['infeasible']
    assert report['table2'][-1]['success_rate'] == 0.0


def test_bad_suites_are_one_line_errors(static_suites: tuple[Path, Path], tmp_path: Path):
    missing = replay('--suite', str(tmp_path / 'none.yaml'), '--out', str(tmp_path / 'o'))
    assert missing.returncode == 2 and missing.stderr.count('\n') == 1
    both = replay('bags/x.bag', '--suite', str(static_suites[0] / 'manifest.yaml'),
                  '--out', str(tmp_path / 'o'))
    assert both.returncode == 2 and 'not both' in both.stderr
    assert not (tmp_path / 'o').exists()
