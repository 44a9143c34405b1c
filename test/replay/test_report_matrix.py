"""Reports and matrix files, without ROS: torn frames.jsonl lines, tables, row parsing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from offemma_planner.evaluation import report as rep
from offemma_planner.replay.matrix import load_matrix
from offemma_planner.replay.settings import RunSpec, UsageError


def test_frame_log_appends_and_a_torn_line_is_cut_on_resume(tmp_path: Path):
    path = tmp_path / 'frames.jsonl'
    with rep.FrameLog(path) as log:
        log.append({'index': 0, 'l2_avg': 0.5})
        log.append({'index': 1, 'l2_avg': None})
    with open(path, 'a', encoding='utf-8') as stream:
        stream.write('{"index": 2, "l2_a')           # a crash in the middle of a write
    assert [r['index'] for r in rep.read_frames(path)] == [0, 1]
    assert path.read_text().count('\n') == 2          # reading alone changes nothing
    rep.read_frames(path, repair=True)
    with rep.FrameLog(path) as log:
        log.append({'index': 2})
    assert [r['index'] for r in rep.read_frames(path)] == [0, 1, 2]
    assert all(json.loads(line) for line in path.read_text().splitlines())


def summary(l2: float, rate: float) -> dict:
    return {'l2_1s': l2, 'l2_2s': l2 * 2, 'l2_3s': l2 * 3, 'l2_avg': l2 * 2,
            'l2_mean_1s': l2, 'l2_mean_2s': l2, 'l2_mean_3s': l2, 'l2_mean_avg': l2,
            'failure_rate': rate, 'frames_scored': 10, 'frames_total': 11, 'frames_no_gt': 1,
            'failures': 1, 'parse_failures': 1, 'timeouts': 0,
            'failure_reasons': {'no_valid_chain: no_list x5': 1}}


def test_tables_name_the_backend_and_follow_the_paper_layouts():
    rows = [rep.TableRow('a', 'cot', 'raw', 'kinematic', 'constant', summary(0.5, 0.1)),
            rep.TableRow('b', 'cot-sc', 'overlay', 'transformers', 'Qwen/Qwen2.5-VL-7B-Instruct',
                         summary(0.25, 0.0656))]
    t1 = rep.table1(rows, (1.0, 2.0, 3.0)).splitlines()
    assert t1[0].startswith('| Method | Backend | Model |')
    assert t1[2] == ('| CoT | kinematic | constant | raw | 0.50 | 1.00 | 1.50 | 1.00 | 10.00 '
                     '| 10 |')
    assert '| COT-SC | transformers | Qwen/Qwen2.5-VL-7B-Instruct | overlay |' in t1[3]
    assert '6.56' in t1[3]
    t3 = rep.table3(rows, (1.0, 2.0, 3.0)).splitlines()
    assert t3[0].startswith('| Row | VP-Block | COT-SC |')
    assert t3[2].startswith('| a | - | - | 0.50 |') and t3[2].endswith('kinematic / constant |')
    assert t3[3].startswith('| b | ✓ | ✓ | 0.25 |')
    md = rep.render_markdown(rows, (1.0, 2.0, 3.0), 'title')
    assert 'Mean-up-to-t' in md and 'no_valid_chain: no_list x5 x1' in md
    csv_text = rep.frames_csv([{'index': 0, 'status': 'ok', 'l2': {'l2_1s': 0.1, 'l2_2s': 0.2,
                                                                   'l2_3s': 0.3},
                                'l2_avg': 0.2, 'l2_mean': None, 'l2_mean_avg': None}],
                              (1.0, 2.0, 3.0))
    header, line = csv_text.splitlines()
    assert header.split(',')[-8:-4] == ['l2_1s', 'l2_2s', 'l2_3s', 'l2_avg']
    assert line.split(',')[-8:-4] == ['0.1000', '0.2000', '0.3000', '0.2000']


def test_versions_report_packages_and_commit():
    info = rep.versions()
    assert info['packages']['rosbags']
    assert 'python' in info


def test_matrix_rows(tmp_path: Path):
    path = tmp_path / 'm.yaml'
    path.write_text('common: {backend: kinematic}\n'
                    'rows:\n'
                    '  - {name: plain, method: cot, vp: off}\n'
                    '  - {name: full, method: cot-sc, vp: on, samples: 3,'
                    ' set: ["planner_node:fusion.rule=robust"]}\n')
    rows = load_matrix(path, RunSpec(sets=('segment_node:stage2.clusters=3',)))
    assert [r.name for r in rows] == ['plain', 'full']
    assert rows[0].visual_prompt == 'raw' and rows[0].backend == 'kinematic'
    assert rows[1].visual_prompt == 'overlay' and rows[1].samples == 3
    assert rows[1].sets == ('segment_node:stage2.clusters=3', 'planner_node:fusion.rule=robust')
    args = rows[0].graph_args('')
    assert '--no-segment' in args and 'planner_node:visual_prompt=raw' in args
    assert '--no-segment' not in rows[1].graph_args('ns')
    assert rows[1].planner_params()['fusion.rule'] == 'robust'


@pytest.mark.parametrize('text, message', [
    ('rows: []\n', 'non-empty list of rows'),
    ('rows:\n  - {name: a, methd: cot}\n', 'unknown keys methd'),
    ('rows:\n  - {name: a, method: cot5}\n', "method 'cot5'"),
    ('rows:\n  - {name: a}\n  - {name: a}\n', 'must be unique'),
    ('rows:\n  - {name: "a/b"}\n', 'must be unique'),
])
def test_bad_matrix_files(tmp_path: Path, text: str, message: str):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(UsageError, match=message):
        load_matrix(path, RunSpec())


def test_stride_and_max_frames():
    from offemma_planner.evaluation.bags import FrameRef, select_frames

    frames = [FrameRef(index=i, stamp_ns=i, log_ns=i) for i in range(10)]
    assert [f.index for f in select_frames(frames, 3)] == [0, 3, 6, 9]
    assert [f.index for f in select_frames(frames, 2, 3)] == [0, 2, 4]
    with pytest.raises(ValueError):
        select_frames(frames, 0)


def test_resume_refuses_other_settings(small_ros1_bag: Path, tmp_path: Path):
    from offemma_planner.evaluation.bags import index_bags
    from offemma_planner.replay.out_dir import check_out as _check_out
    from offemma_planner.replay.settings import RUN_FILE, ReplaySettings

    index = index_bags([small_ros1_bag])
    out = tmp_path / 'out'
    out.mkdir()
    settings = ReplaySettings(bags=[small_ros1_bag], out=out, resume=True)
    identity = _check_out(settings, out, RunSpec(method='cot'), index)
    rep.write_json(out / RUN_FILE, {'identity': identity})
    (out / rep.FRAMES_FILE).write_text('{"index": 0}\n')
    assert _check_out(settings, out, RunSpec(method='cot'), index) == identity
    with pytest.raises(UsageError, match='other bags or settings'):
        _check_out(settings, out, RunSpec(method='cot-sc'), index)
    settings.stride = 2
    with pytest.raises(UsageError, match='other bags or settings'):
        _check_out(settings, out, RunSpec(method='cot'), index)
    settings.resume = False
    with pytest.raises(UsageError, match='--resume'):
        _check_out(settings, out, RunSpec(method='cot'), index)


def test_run_params_are_resolved_as_the_launcher_does(tmp_path: Path):
    spec = RunSpec(backend='kinematic', samples=3,
                   sets=('planner_node:fusion.eps=0.25', 'segment_node:stage2.clusters=3'))
    params = spec.planner_params('car1')
    assert params['backend'] == 'kinematic' and params['samples'] == 3
    assert params['fusion.eps'] == 0.25            # typed, as the node receives it
    with pytest.raises(UsageError, match=r"no parameter 'fusion\.epsilon'"):
        RunSpec(sets=('planner_node:fusion.epsilon=1',)).planner_params()


def test_a_bad_set_is_refused_before_anything_runs(small_ros1_bag: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]):
    from offemma_planner.replay import cli

    out = tmp_path / 'out'
    code = cli.main([str(small_ros1_bag), '--out', str(out), '--no-progress',
                     '--set', 'planner_node:no_such_param=1'])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == cli.EXIT_USAGE and len(err) == 1
    assert 'no_such_param' in err[0] and err[0].startswith('offemma-replay: error: ')
    assert not out.exists()
