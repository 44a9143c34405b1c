"""Shards without ROS: I/N and the schedulers' variables, the blocks, and merge's checks on
shard directories written here (the end-to-end merge of real replays is in
test_replay_scale.py)."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.scoring import ScoringConfig, aggregate
from offemma_planner.evaluation.shards import Shard, parse_shard
from offemma_planner.replay.merge import merge
from offemma_planner.replay.out_dir import check_out
from offemma_planner.replay.settings import RUN_FILE, ReplaySettings, RunSpec, UsageError


@pytest.mark.parametrize('frames', [0, 1, 7, 10, 41])
@pytest.mark.parametrize('count', [1, 3, 4])
def test_blocks_partition_the_frames_in_order(frames: int, count: int) -> None:
    items = list(range(frames))
    blocks = [Shard(i, count).block(items) for i in range(count)]
    assert [x for block in blocks for x in block] == items
    assert max(map(len, blocks)) - min(map(len, blocks)) <= 1


@pytest.mark.parametrize(('text', 'environ', 'expected'), [
    ('2/5', {}, (2, 5)),
    (' 0/1 ', {}, (0, 1)),
    ('auto', {'SLURM_ARRAY_TASK_ID': '3', 'SLURM_ARRAY_TASK_COUNT': '4'}, (3, 4)),
    # --array=1-4: ids start at 1; --array=0-9:3 steps by 3
    ('auto', {'SLURM_ARRAY_TASK_ID': '1', 'SLURM_ARRAY_TASK_COUNT': '4',
              'SLURM_ARRAY_TASK_MIN': '1'}, (0, 4)),
    ('auto', {'SLURM_ARRAY_TASK_ID': '6', 'SLURM_ARRAY_TASK_COUNT': '4',
              'SLURM_ARRAY_TASK_MIN': '0', 'SLURM_ARRAY_TASK_STEP': '3'}, (2, 4)),
    ('auto/4', {'SLURM_ARRAY_TASK_ID': '1', 'SLURM_ARRAY_TASK_COUNT': '4'}, (1, 4)),
    ('auto/10', {'JOB_COMPLETION_INDEX': '9'}, (9, 10)),
])
def test_parse_shard(text: str, environ: dict[str, str], expected: tuple[int, int]) -> None:
    shard = parse_shard(text, environ)
    assert (shard.index, shard.count) == expected
    assert str(shard) == f'{expected[0]}/{expected[1]}'


@pytest.mark.parametrize(('text', 'environ', 'message'), [
    ('3/3', {}, 'need 0 <= I < N'),
    ('-1/3', {}, 'need 0 <= I < N'),
    ('1/0', {}, 'need 0 <= I < N'),
    ('2', {}, 'takes I/N'),
    ('a/3', {}, 'must be an integer'),
    ('auto', {}, 'neither SLURM_ARRAY_TASK_ID'),
    ('auto', {'JOB_COMPLETION_INDEX': '2'}, 'give the Job'),
    ('auto/3', {'SLURM_ARRAY_TASK_ID': '1', 'SLURM_ARRAY_TASK_COUNT': '4'}, 'has 4 tasks'),
    ('auto/3', {'JOB_COMPLETION_INDEX': '3'}, 'need 0 <= I < N'),
    ('auto', {'SLURM_ARRAY_TASK_ID': 'x', 'SLURM_ARRAY_TASK_COUNT': '4'}, 'must be an integer'),
])
def test_bad_shards_are_one_line_usage_errors(text: str, environ: dict[str, str],
                                              message: str) -> None:
    with pytest.raises(UsageError, match=message) as info:
        parse_shard(text, environ)
    assert '\n' not in str(info.value)


@pytest.mark.parametrize('argv', [['--shard', '-1/2'], ['--shard=-1/2']])
def test_a_negative_shard_is_our_one_line_error(argv: list[str], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    """Not argparse's "expected one argument": argparse takes '-1/2' for an option."""
    from offemma_planner.replay.cli import main

    bag = tmp_path / 'missing.bag'
    assert main([str(bag), *argv, '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert '--shard takes I/N' in err and 'expected one argument' not in err, err


def record(index: int, l2: float | None, status: str = 'ok') -> dict[str, Any]:
    l2s = None if l2 is None else {'l2_1s': l2, 'l2_2s': 2 * l2, 'l2_3s': 3 * l2}
    means = None if l2 is None else {'l2_mean_1s': l2, 'l2_mean_2s': 1.5 * l2,
                                     'l2_mean_3s': 2 * l2}
    return {'index': index, 'stamp': 100.0 + index, 't_rel': float(index), 'status': status,
            'failure': None if status == 'ok' else 'timeout', 'parse_failure': False,
            'l2': l2s, 'l2_mean': means, 'l2_avg': None if l2 is None else 2 * l2,
            'l2_mean_avg': None if l2 is None else 2 * l2, 'pred': None, 'pred_offsets': None,
            'chains': [], 'gt_path': None, 'latency_s': 0.1, 'backend': 'kinematic',
            'model': 'm', 'method': 'cot-sc', 'samples': 5, 'timings_ms': None}


def write_shard(path: Path, index: int, count: int, records: list[dict[str, Any]],
                identity: dict[str, Any] | None = None, selected: int | None = None) -> Path:
    path.mkdir(parents=True)
    identity = {**(identity or {'bags': ['a.bag'], 'stride': 1}),
                'shard': {'index': index, 'count': count}}
    rep.write_json(path / RUN_FILE, {'identity': identity})
    rep.write_json(path / rep.REPORT_JSON, {
        'frames_selected': len(records) if selected is None else selected,
        'configuration': {'planner': {'backend': 'kinematic', 'visual_prompt': 'overlay'}},
        'bags': {'frames': 9}, 'replay_s': 1.0, 'throughput_fps': 3.0})
    with rep.FrameLog(path / rep.FRAMES_FILE) as log:
        for r in records:
            log.append(r)
    return path


def test_merge_is_the_union_of_the_records(tmp_path: Path) -> None:
    records = [record(0, 0.1), record(1, 0.3), record(2, None, 'failure'), record(3, 0.2),
               record(4, 0.5), record(5, None, 'no_gt')]
    shards = [write_shard(tmp_path / f's{i}', i, 3, records[2 * i:2 * i + 2]) for i in range(3)]
    settings = ReplaySettings(bags=[], out=tmp_path / 'merged')
    report = merge(tmp_path / 'merged', shards[::-1], settings)  # any order
    whole = aggregate(records, settings.scoring)
    assert {key: report[key] for key in whole} == whole
    assert report['frames_total'] == 6 and report['failures'] == 1
    assert report['frames_selected'] == 6 and len(report['shards']) == 3
    merged = rep.read_frames(tmp_path / 'merged' / rep.FRAMES_FILE)
    assert merged == records
    assert json.loads((tmp_path / 'merged' / rep.REPORT_JSON).read_text()) == report
    for name in (rep.REPORT_MD, rep.FRAMES_CSV):
        assert (tmp_path / 'merged' / name).stat().st_size > 0


@pytest.mark.parametrize(('layout', 'message'), [
    ([(0, 3), (2, 3)], 'missing 1'),
    ([(0, 2), (0, 2), (1, 2)], 'twice 0'),
    ([(0, 2), (1, 3)], 'one of 2'),
])
def test_merge_refuses_a_bad_set_of_shards(tmp_path: Path, layout: list[tuple[int, int]],
                                           message: str) -> None:
    shards = [write_shard(tmp_path / f's{n}', i, count, [record(10 * n, 0.1)])
              for n, (i, count) in enumerate(layout)]
    with pytest.raises(UsageError, match=message):
        merge(tmp_path / 'merged', shards, ReplaySettings(bags=[], out=tmp_path))
    assert not (tmp_path / 'merged').exists()  # nothing written


def test_merge_refuses_other_runs_incomplete_shards_and_overlaps(tmp_path: Path) -> None:
    settings = ReplaySettings(bags=[], out=tmp_path)
    a = write_shard(tmp_path / 'a', 0, 2, [record(0, 0.1)])
    other = write_shard(tmp_path / 'b', 1, 2, [record(1, 0.1)],
                        identity={'bags': ['other.bag'], 'stride': 1})
    with pytest.raises(UsageError, match='other bags or settings'):
        merge(tmp_path / 'm1', [a, other], settings)
    short = write_shard(tmp_path / 'c', 1, 2, [record(1, 0.1)], selected=2)
    with pytest.raises(UsageError, match='holds 1 of its 2 frames'):
        merge(tmp_path / 'm2', [a, short], settings)
    overlap = write_shard(tmp_path / 'd', 1, 2, [record(0, 0.1)])
    with pytest.raises(UsageError, match='frame 0 is in both'):
        merge(tmp_path / 'm3', [a, overlap], settings)
    with pytest.raises(UsageError, match='not a finished replay'):
        merge(tmp_path / 'm4', [a, tmp_path / 'nowhere'], settings)


@pytest.mark.parametrize(('key', 'mine', 'theirs'), [
    ('max_frames', 10, 20),
    ('scoring', {'horizons': [1.0, 2.0, 3.0], 'failure_l2_m': 10.0},
     {'horizons': [1.0, 2.0, 3.0], 'failure_l2_m': 3.0}),
])
def test_merge_names_the_setting_that_differs(tmp_path: Path, key: str, mine: Any,
                                              theirs: Any) -> None:
    base = {'bags': ['a.bag'], 'stride': 1}
    a = write_shard(tmp_path / 'a', 0, 2, [record(0, 0.1)], identity={**base, key: mine})
    b = write_shard(tmp_path / 'b', 1, 2, [record(1, 0.1)], identity={**base, key: theirs})
    with pytest.raises(UsageError, match=f'{key} differ'):
        merge(tmp_path / 'merged', [a, b], ReplaySettings(bags=[], out=tmp_path))
    assert not (tmp_path / 'merged').exists()


def test_merge_scores_as_the_shards_did(tmp_path: Path) -> None:
    """Shards run with --failure-l2 0.5 and two horizons merge with those, whatever the
    merge's command line says: the report says which, and its table has their columns."""
    scoring = {'horizons': [1.0, 2.0], 'failure_l2_m': 0.5}
    identity = {'bags': ['a.bag'], 'stride': 1, 'scoring': scoring}
    records = [record(0, 0.1), record(1, 0.4)]   # l2_avg 0.2 and 0.8
    shards = [write_shard(tmp_path / f's{i}', i, 2, records[i:i + 1], identity=identity)
              for i in range(2)]
    report = merge(tmp_path / 'merged', shards, ReplaySettings(bags=[], out=tmp_path))
    assert report['scoring'] == scoring
    table = (tmp_path / 'merged' / rep.REPORT_MD).read_text()
    assert 'L2(m) 2s' in table and 'L2(m) 3s' not in table


def test_the_run_identity_holds_what_decides_the_scores(tmp_path: Path) -> None:
    """--max-frames and the scoring are part of run.json's identity, so that shards and
    resumed runs made with other values are told apart."""
    index = SimpleNamespace(frames=list(range(5)))
    run = RunSpec(params_file='offemma.params.yaml')
    plain = check_out(ReplaySettings(bags=[], out=tmp_path / 'a'), tmp_path / 'a', run, index)
    fewer = check_out(ReplaySettings(bags=[], out=tmp_path / 'b', max_frames=3),
                      tmp_path / 'b', run, index)
    stricter = check_out(ReplaySettings(bags=[], out=tmp_path / 'c',
                                        scoring=ScoringConfig(failure_l2_m=2.0)),
                         tmp_path / 'c', run, index)
    assert plain not in (fewer, stricter)
    assert fewer['max_frames'] == 3 and stricter['scoring']['failure_l2_m'] == 2.0


def test_merge_out_that_is_a_file_or_under_one_is_one_usage_error(tmp_path: Path) -> None:
    shard = write_shard(tmp_path / 's0', 0, 1, [record(0, 0.1)])
    file = tmp_path / 'file'
    file.write_text('x')
    for out in (file, file / 'below'):
        with pytest.raises(UsageError, match='--merge OUT'):
            merge(out, [shard], ReplaySettings(bags=[], out=tmp_path))
