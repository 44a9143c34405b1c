"""The plan guard in the replay's outputs: per-frame verdicts, the report's counts and
columns, and --oracle-labels on a bag without ground truth. No ROS."""

from __future__ import annotations

from pathlib import Path

import pytest

from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.scoring import aggregate, guard_of
from offemma_planner.planning.planner_config import PlannerConfig
from offemma_planner.replay import cli


def reasoning(verdict: str, action: str = 'none', mode: str = 'stop') -> dict:
    return {'guard': {'mode': mode, 'verdict': verdict, 'action': action,
                      'dropped_chains': [], 'labels': 'ok',
                      'fused': {'reason': f'{verdict} because', 'first_unsafe_t_s': 2.5}}}


def test_a_frames_guard_outcome_comes_from_its_reasoning_record() -> None:
    assert guard_of(reasoning('unsafe', 'stop')) == {
        'mode': 'stop', 'verdict': 'unsafe', 'action': 'stop', 'dropped_chains': [],
        'labels': 'ok', 'reason': 'unsafe because', 'first_unsafe_t_s': 2.5}
    assert guard_of(None) is None
    assert guard_of({'guard': {'mode': 'off'}}) is None
    assert guard_of({}) is None


def test_the_report_counts_unsafe_and_stopped_frames() -> None:
    l2 = {'l2_1s': 1.0, 'l2_2s': 2.0, 'l2_3s': 3.0}
    mean = {'l2_mean_1s': 1.0, 'l2_mean_2s': 1.5, 'l2_mean_3s': 2.0}
    frames = [{'index': i, 'status': 'ok', 'l2': l2, 'l2_avg': 2.0, 'l2_mean': mean,
               'l2_mean_avg': 1.5, 'guard': guard_of(r)}
              for i, r in enumerate([reasoning('unsafe', 'stop'), reasoning('ok'),
                                     reasoning('unseen'), reasoning('unsafe', 'stop')])]
    summary = aggregate(frames)
    assert (summary['guard_frames'], summary['guard_unsafe'], summary['guard_unseen'],
            summary['guard_stopped']) == (4, 2, 1, 2)
    row = rep.TableRow('guarded', 'cot-sc', 'overlay', 'kinematic', 'constant', summary)
    md = rep.render_markdown([row], (1.0, 2.0, 3.0), 'title')
    head = next(line for line in md.splitlines() if line.startswith('| Row | Backend | Total'))
    line = [line for line in md.splitlines() if line.startswith('| guarded |')][-1]
    assert head.endswith('| Guard unsafe | Guard stopped |')
    assert line.endswith('| 2 | 2 |')
    unguarded = rep.TableRow('plain', 'cot-sc', 'overlay', 'kinematic', 'constant',
                             aggregate([{**f, 'guard': None} for f in frames]))
    plain = rep.render_markdown([unguarded], (1.0, 2.0, 3.0), 'title')
    assert [x for x in plain.splitlines() if x.startswith('| plain |')][-1].endswith('| - | - |')
    header, first = rep.frames_csv(frames[:1], (1.0,)).splitlines()
    fields = header.split(',')
    values = first.split(',')
    assert values[fields.index('guard_verdict')] == 'unsafe'
    assert values[fields.index('guard_action')] == 'stop'


def test_guard_mode_off_survives_yaml_reading_it_as_false() -> None:
    # `--set planner_node:guard.mode=off` and `guard.mode: off` are YAML 1.1 booleans
    assert PlannerConfig.from_params({'guard.mode': False}).guard_mode == 'off'
    assert PlannerConfig.from_params({'guard.mode': 'chains'}).guard_mode == 'chains'




def test_oracle_labels_need_a_bag_with_ground_truth(repo_root: Path, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    status = cli.main([str(repo_root / 'bags' / 'rellis_like_arc.bag'), '--oracle-labels',
                       '--backend', 'kinematic', '--out', str(tmp_path / 'out')])
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1 and '/offemma/scenario/labels' in err
    assert not (tmp_path / 'out').exists()
