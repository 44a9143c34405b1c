"""offemma-scenario build when things go wrong: an interrupted build, the schedulers' shard
variables, a --shard value that looks like an option, a manifest read from elsewhere."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from offemma_planner.core.errors import UsageError
from offemma_planner.evaluation.shards import parse_shard, shard_value_joined
from offemma_planner.scenario import builder
from offemma_planner.scenario.cli import main as scenario_main
from offemma_planner.scenario.model import MANIFEST_FILE, load_manifest


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` (hidden ones too) with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes()
            for p in sorted(folder.rglob('*')) if p.is_file()}


def interrupt_after_first_case(monkeypatch: pytest.MonkeyPatch, how: str) -> list[str]:
    """write_case writes its bag, then the build is interrupted `how`; returns the bags."""
    written: list[str] = []
    original = builder.write_case

    def write_then_stop(path: Path, *args: Any, **kwargs: Any) -> None:
        original(path, *args, **kwargs)
        written.append(path.name)
        if how == 'KeyboardInterrupt':
            raise KeyboardInterrupt
        os.kill(os.getpid(), signal.SIGINT if how == 'SIGINT' else signal.SIGTERM)

    monkeypatch.setattr(builder, 'write_case', write_then_stop)
    return written


INTERRUPTS = [('KeyboardInterrupt', 130), ('SIGINT', 130), ('SIGTERM', 143)]


class UnhandledSigtermError(Exception):
    """SIGTERM reached the test's own handler: the CLI did not take it."""


@pytest.fixture(autouse=True)
def sigterm_guard() -> Iterator[None]:
    """A SIGTERM the CLI does not handle fails the test instead of killing pytest."""
    def missed(signum: int, frame: object) -> None:
        raise UnhandledSigtermError

    earlier = signal.signal(signal.SIGTERM, missed)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, earlier)


@pytest.mark.parametrize(('how', 'status'), INTERRUPTS)
def test_an_interrupted_new_build_leaves_nothing(how: str, status: int, source_bag: Path,
                                                 tmp_path: Path, monkeypatch, capsys) -> None:
    out = tmp_path / 'new' / 'suite'   # neither folder exists yet
    written = interrupt_after_first_case(monkeypatch, how)
    earlier_sigterm = signal.getsignal(signal.SIGTERM)
    assert scenario_main(['build', str(out), '--from', str(source_bag), '--types', 'static',
                          '--cases-per-type', '2']) == status
    assert len(written) == 1   # one case bag was done when it stopped
    assert sorted(tmp_path.iterdir()) == []   # no bag, no temp folder, no parent made
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'as it was before the build' in err, err
    assert signal.getsignal(signal.SIGTERM) == earlier_sigterm


@pytest.mark.parametrize(('how', 'status'), INTERRUPTS)
def test_an_interrupted_forced_rebuild_keeps_the_earlier_suite(
        how: str, status: int, suite: Path, tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / 'suite'
    assert scenario_main(['build', str(out), '--manifest', str(suite / MANIFEST_FILE)]) == 0
    (out / 'notes.txt').write_text('mine')
    before = snapshot(out)
    interrupt_after_first_case(monkeypatch, how)
    assert scenario_main(['build', str(out), '--manifest', str(suite / MANIFEST_FILE),
                          '--force']) == status
    assert snapshot(out) == before   # the earlier suite whole, nothing beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ['suite']


@pytest.mark.parametrize(('environ', 'expected'), [
    # --array=1-5:2 (ids 1, 3, 5)
    ({'SLURM_ARRAY_TASK_ID': '3', 'SLURM_ARRAY_TASK_MIN': '1', 'SLURM_ARRAY_TASK_STEP': '2',
      'SLURM_ARRAY_TASK_MAX': '5', 'SLURM_ARRAY_TASK_COUNT': '3'}, (1, 3)),
    ({'SLURM_ARRAY_TASK_ID': '10', 'SLURM_ARRAY_TASK_MIN': '4', 'SLURM_ARRAY_TASK_STEP': '3',
      'SLURM_ARRAY_TASK_COUNT': '3'}, (2, 3)),
])
def test_a_slurm_array_task_counts_from_min_by_step(environ: dict[str, str],
                                                    expected: tuple[int, int]) -> None:
    shard = parse_shard('auto', environ)
    assert (shard.index, shard.count) == expected


@pytest.mark.parametrize(('environ', 'message'), [
    # task 1 of --array=0-4:2 does not exist: it is not shard 0
    ({'SLURM_ARRAY_TASK_ID': '1', 'SLURM_ARRAY_TASK_MIN': '0', 'SLURM_ARRAY_TASK_STEP': '2',
      'SLURM_ARRAY_TASK_COUNT': '3'}, 'not MIN \\+ k \\* STEP'),
    ({'SLURM_ARRAY_TASK_ID': '8', 'SLURM_ARRAY_TASK_MIN': '0', 'SLURM_ARRAY_TASK_STEP': '2',
      'SLURM_ARRAY_TASK_COUNT': '3'}, 'not MIN \\+ k \\* STEP'),
    ({'SLURM_ARRAY_TASK_ID': '0', 'SLURM_ARRAY_TASK_MIN': '0', 'SLURM_ARRAY_TASK_STEP': '2',
      'SLURM_ARRAY_TASK_MAX': '9', 'SLURM_ARRAY_TASK_COUNT': '3'}, 'MAX is not'),
    ({'SLURM_ARRAY_TASK_ID': '2', 'SLURM_ARRAY_TASK_STEP': '0',
      'SLURM_ARRAY_TASK_COUNT': '3'}, 'at least 1'),
    ({'SLURM_ARRAY_TASK_ID': '2', 'SLURM_ARRAY_TASK_COUNT': '4',
      'JOB_COMPLETION_INDEX': '2'}, 'both SLURM_ARRAY_TASK_ID'),
    ({'SLURM_ARRAY_TASK_ID': '1', 'SLURM_ARRAY_TASK_COUNT': '4',
      'JOB_COMPLETION_INDEX': '3'}, 'JOB_COMPLETION_INDEX \\(3'),
])
def test_inconsistent_scheduler_variables_are_refused(environ: dict[str, str],
                                                      message: str) -> None:
    with pytest.raises(UsageError, match=message) as info:
        parse_shard('auto/3' if 'JOB_COMPLETION_INDEX' not in environ else 'auto/4', environ)
    assert '\n' not in str(info.value)


def test_a_shard_of_the_suite_is_its_block_of_the_cases(suite: Path, tmp_path: Path,
                                                        monkeypatch) -> None:
    """Task 3 of --array=1-3:2 is shard 1 of 2: the last two of the suite's three cases,
    the same bytes as in the whole suite."""
    for name, value in (('ID', '3'), ('MIN', '1'), ('STEP', '2'), ('MAX', '3'),
                        ('COUNT', '2')):
        monkeypatch.setenv(f'SLURM_ARRAY_TASK_{name}', value)
    monkeypatch.delenv('JOB_COMPLETION_INDEX', raising=False)
    out = tmp_path / 'shard1'
    assert scenario_main(['build', str(out), '--manifest', str(suite), '--shard',
                          'auto']) == 0
    whole, part = load_manifest(suite), load_manifest(out)
    assert [c.case_id for c in part.cases] == [c.case_id for c in whole.cases[1:]]
    for case in part.cases:
        assert part.bag_path(case).read_bytes() == whole.bag_path(case).read_bytes()


@pytest.mark.parametrize('args', [['--shard', '-1/2'], ['--shard=-1/2'], ['--shard', '2/2'],
                                  ['--shard', '-0/0']])
def test_a_shard_out_of_range_is_our_one_line_error(args: list[str], source_bag: Path,
                                                    tmp_path: Path, capsys) -> None:
    out = tmp_path / 'out'
    assert scenario_main(['build', str(out), '--from', str(source_bag), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0, err
    assert '--shard takes I/N with 0 <= I < N' in err and 'expected one argument' not in err
    assert not out.exists()


def test_only_a_shard_value_is_joined_to_its_option() -> None:
    assert shard_value_joined(['x', '--shard', '-1/2', '--force']) == [
        'x', '--shard=-1/2', '--force']
    assert shard_value_joined(['--shard', '--force']) == ['--shard', '--force']
    assert shard_value_joined(['--from', '-1/2']) == ['--from', '-1/2']


def test_sources_given_relative_are_found_from_another_directory(
        source_bag: Path, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(source_bag.parent)
    first = tmp_path / 'first'
    assert scenario_main(['build', str(first), '--from', source_bag.name, '--types', 'static',
                          '--cases-per-type', '1']) == 0
    assert load_manifest(first).cases[0].sources == (str(source_bag),)
    monkeypatch.chdir(tmp_path)
    assert scenario_main(['build', 'again', '--manifest', str(first / MANIFEST_FILE)]) == 0
    assert snapshot(tmp_path / 'again') == snapshot(first)


def relative_manifest(suite: Path, folder: Path, source: str) -> Path:
    """The suite's manifest with its sources written as `source` (an old or a hand-written
    manifest), alone in `folder`."""
    data = yaml.safe_load((suite / MANIFEST_FILE).read_text())
    text = (suite / MANIFEST_FILE).read_text()
    for line in data['cases']:
        text = text.replace(f'sources: [{line["sources"][0]}]', f'sources: [{source}]')
    assert text.count(f'sources: [{source}]') == len(data['cases'])
    folder.mkdir(parents=True)
    (folder / MANIFEST_FILE).write_text(text)
    return folder / MANIFEST_FILE


@pytest.mark.parametrize('layout', ['beside the manifest', 'old: the working directory'])
def test_relative_sources_of_a_manifest_are_found(layout: str, suite: Path, source_bag: Path,
                                                  tmp_path: Path, monkeypatch) -> None:
    folder = tmp_path / 'manifests' / 'suite'
    if layout == 'beside the manifest':
        monkeypatch.chdir(tmp_path)
        source = os.path.relpath(source_bag, folder)
    else:
        monkeypatch.chdir(source_bag.parent)
        source = source_bag.name
    manifest = relative_manifest(suite, folder, source)
    out = tmp_path / 'rebuilt'
    assert scenario_main(['build', str(out), '--manifest', str(manifest)]) == 0
    rebuilt = load_manifest(out)
    assert all(c.sources == (str(source_bag),) for c in rebuilt.cases)   # absolute from now
    assert snapshot(out) == snapshot(suite)


def test_a_relative_source_found_nowhere_is_one_line(suite: Path, tmp_path: Path,
                                                     monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    manifest = relative_manifest(suite, tmp_path / 'm', 'gone/arc.bag')
    assert scenario_main(['build', str(tmp_path / 'out'), '--manifest', str(manifest)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count('\n') == 0 and 'neither beside the manifest' in err, err
    assert not (tmp_path / 'out').exists()
