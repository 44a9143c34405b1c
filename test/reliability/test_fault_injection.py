"""Fault injection (issue 8): real processes, real DDS, real bags with broken frames.

Bounded in time: every process is started with a timeout and killed at the end, and the bags
are small (240x150, a few frames).
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.launcher.graph import STOP_GRACE_S
from offemma_planner.replay.graph_process import GraphProcess, graphs_running

from .faults import break_frames, empty_jpeg, garbage_jpeg, short_data, zero_size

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


# -- replays of broken bags, killed replays ------------------------------------------------

SMALL = {'width': 240, 'height': 150}
# Long enough that no replay of it finishes between the test seeing its first frames and its
# signal arriving, however loaded the machine (8 frames once did, and --resume had nothing left).
KILLED_BAG_FRAMES = 40


def _replay_cmd(bags: list[Path], out: Path, *extra: str) -> list[str]:
    return [*_console('offemma-replay', 'offemma_planner.replay.cli'), *map(str, bags),
            '--out', str(out), '--backend', 'kinematic', '--no-progress', '--timeout', '20',
            '--startup-timeout', '90', '--record-images', 'none', *extra]


def _run(cmd: list[str], timeout: float = 150) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def _alive(pid: int) -> bool:
    """Whether a process runs (a zombie waiting for its parent counts as gone)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != 'Z'


def _children(pid: int) -> list[int]:
    """The pids whose parent is pid (Linux /proc)."""
    found = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def _node_pids(graph_log: Path) -> list[int]:
    return [int(line.rsplit('(pid ', 1)[1].rstrip(')\n'))
            for line in graph_log.read_text().splitlines() if 'started' in line and '(pid ' in line]


def _wait(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


@pytest.fixture(scope='module')
def raw_bag_with_bad_frames(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """KILLED_BAG_FRAMES raw frames, the 3rd of them 0x0 (and one the replay draws its plan
    into, camera_NNNNN.png) and the 6th short of data."""
    folder = tmp_path_factory.mktemp('bad_raw')
    good = make_bag(folder / 'good', BagSpec(fmt='mcap', frames=KILLED_BAG_FRAMES,
                                             **SMALL)).path
    return break_frames(good, folder / 'bad', {2: zero_size, 5: short_data})


def _lines(path: Path) -> int:
    return path.read_bytes().count(b'\n') if path.exists() else 0


def _start(cmd: list[str], log: Path, **kwargs: Any) -> subprocess.Popen[bytes]:
    with open(log, 'ab') as stream:
        return subprocess.Popen(cmd, stdout=stream, stderr=subprocess.STDOUT, **kwargs)


def _no_graph_left(started: list[int]) -> None:
    """Every process the replay started is gone within the graph's own stop ladder (SIGINT,
    then SIGTERM after OFFEMMA_GRAPH_STOP_GRACE_S, then SIGKILL), and no OFF-EMMA graph is
    left in this test's domain."""
    try:
        assert _wait(lambda: not any(_alive(pid) for pid in started), 2 * STOP_GRACE_S + 10), \
            [pid for pid in started if _alive(pid)]
        assert graphs_running('') == []
    finally:
        for pid in started:   # what a failed check left: never into the next test
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_killed_interrupted_and_disk_full_replays_lose_nothing(
        raw_bag_with_bad_frames: Path, tmp_path: Path) -> None:
    """One replay, stopped four ways and resumed each time, ends with every frame once: the
    two broken ones bad_image at once, the others scored."""
    out = tmp_path / 'out'
    frames = out / 'frames.jsonl'
    log = tmp_path / 'replays.log'
    cmd = _replay_cmd([raw_bag_with_bad_frames], out)

    def started_and_running(proc: subprocess.Popen[bytes], lines: int) -> list[int]:
        assert _wait(lambda: _lines(frames) >= lines or proc.poll() is not None, 120)
        assert proc.poll() is None, log.read_text()[-3000:]
        return _children(proc.pid) + _node_pids(out / 'graph.log')

    # 1. SIGTERM, and a second one while it stops: the report is still written
    first = _start(cmd, log)
    started = started_and_running(first, 2)
    first.send_signal(signal.SIGTERM)
    time.sleep(0.3)
    first.send_signal(signal.SIGTERM)
    assert first.wait(60) == 130, log.read_text()[-3000:]
    assert json.loads((out / 'report.json').read_text())['interrupted'] is True
    _no_graph_left(started)

    # 2. SIGKILL (as the OOM killer does): the graph and its nodes go too
    done = _lines(frames)
    second = _start([*cmd, '--resume'], log)
    started = started_and_running(second, done + 1)
    second.kill()
    second.wait(10)
    _no_graph_left(started)
    assert list(out.glob(f'.replay-mcap.{second.pid}.*')), 'the killed recorder left no dir'

    # 3. the disk fills up (a file size limit): one error line, the frames kept
    done = _lines(frames)
    limit = frames.stat().st_size + 200

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    third = subprocess.run([*cmd, '--resume'], capture_output=True, text=True, timeout=150,
                           preexec_fn=small_files, check=False)
    assert third.returncode == 1, third.stderr[-3000:]
    assert 'cannot write in' in third.stderr and 'Traceback' not in third.stderr, third.stderr
    assert _lines(frames) == done
    assert graphs_running('') == []

    # 4. resumed to the end: each frame once, the killed run's recording dir cleared
    fourth = _run([*cmd, '--resume'])
    assert fourth.returncode == 0, fourth.stderr[-3000:]
    report = json.loads((out / 'report.json').read_text())
    assert report['frames_total'] == KILLED_BAG_FRAMES
    assert report['frames_ok'] == KILLED_BAG_FRAMES - 2
    assert report['failure_kinds'] == {'bad_image': 2}, report['failure_reasons']
    records = [json.loads(line) for line in frames.read_text().splitlines()
               if line.endswith('}')]
    assert sorted(r['index'] for r in records) == list(range(KILLED_BAG_FRAMES))
    bad = {r['index']: r for r in records if r['status'] == 'failure'}
    assert set(bad) == {2, 5}
    assert 'zero size' in bad[2]['failure'] and 'truncated' in bad[5]['failure']
    assert all((r['latency_s'] or 0.0) < 10.0 for r in bad.values())   # not a timeout
    assert not list(out.glob('.replay-mcap.*'))   # the killed one's cleared (its .mcap, if
    # any bytes reached it, kept as replay.unfinished-PID.mcap: test_hostile_inputs)
    assert not (out / 'camera_00002.png').exists() and (out / 'camera_00000.png').exists()

    # 5. --resume --max-frames 3 on the finished run reports those 3, starting nothing
    fifth = _run([*cmd, '--resume', '--max-frames', '3'])
    assert fifth.returncode == 0, fifth.stderr[-3000:]
    assert json.loads((out / 'report.json').read_text())['frames_total'] == 3


def test_undecodable_and_empty_jpegs_are_bad_images_and_the_rest_is_scored(
        tmp_path: Path) -> None:
    good = make_bag(tmp_path / 'good', BagSpec(fmt='mcap', frames=6, compressed_images=True,
                                               **SMALL)).path
    bag = break_frames(good, tmp_path / 'bad', {0: garbage_jpeg, 3: empty_jpeg})
    out = tmp_path / 'out'
    started = time.monotonic()
    result = _run(_replay_cmd([bag], out, '--vp', 'off'))   # the planner reads the frames
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads((out / 'report.json').read_text())
    assert report['failure_kinds'] == {'bad_image': 2}, report['failure_reasons']
    assert report['frames_ok'] == 4 and report['frames_total'] == 6
    reasons = ' '.join(report['failure_reasons'])
    assert 'does not decode' in reasons and 'no data' in reasons
    assert time.monotonic() - started < 90   # no frame waited for its timeout


def test_a_replay_refuses_to_start_beside_a_graph_already_running(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[2]
    stray = GraphProcess(['--params', str(repo / 'config' / 'offemma.params.yaml'),
                          '--use-sim-time', '--backend', 'kinematic', '--no-segment',
                          '--set', 'planner_node:visual_prompt=raw'], tmp_path / 'stray.log')
    stray.start()
    try:
        stray.wait_ready(120)
        bag = make_bag(tmp_path / 'bag', BagSpec(fmt='mcap', frames=2, **SMALL)).path
        out = tmp_path / 'out'
        result = _run(_replay_cmd([bag], out))
        assert result.returncode == 2, result.stderr[-3000:]
        line, = [ln for ln in result.stderr.splitlines() if 'error' in ln]
        assert 'an OFF-EMMA graph already runs' in line
        assert stray.proc is not None and f'pid {stray.proc.pid} (offemma-graph)' in line
        assert 'planner_node' in line and not out.exists()
    finally:
        stray.stop()
