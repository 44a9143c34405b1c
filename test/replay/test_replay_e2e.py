"""End to end: generated bags replayed through the real multi-process graph (offemma-graph
started by offemma-replay, Fast DDS between processes), scored against the generator's truth.

The kinematic backend keeps the last speed and curvature: on a constant-curvature drive it
is exact (L2 near zero), on an s-curve (changing curvature) it is not.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.evaluation.report import read_frames

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SMALL = {'width': 480, 'height': 300}


def replay_cmd(bag: Path, out: Path, *extra: str) -> list[str]:
    script = Path(sys.executable).with_name('offemma-replay')   # the console script
    launcher = [str(script)] if script.exists() else [sys.executable, '-m',
                                                      'offemma_planner.replay.cli']
    return [*launcher, str(bag), '--out', str(out),
            '--backend', 'kinematic', '--no-progress', '--timeout', '30',
            '--startup-timeout', '120', *extra]


def run_replay(cmd: list[str], timeout: float = 240) -> subprocess.CompletedProcess[str]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def test_ros1_arc_scores_near_zero(tmp_path: Path):
    bag = make_bag(tmp_path / 'arc.bag', BagSpec(fmt='ros1', frames=6, rate_hz=5.0,
                                                 drive='arc', curvature=0.08, **SMALL)).path
    out = tmp_path / 'out'
    result = run_replay(replay_cmd(bag, out))
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'kinematic' in result.stdout      # the printed table names the backend
    report = json.loads((out / 'report.json').read_text())
    assert report['frames_total'] == 6
    assert report['frames_scored'] == 6
    assert report['failures'] == 0 and report['failure_rate'] == 0.0
    assert report['backend'] == 'kinematic'
    for key in ('l2_1s', 'l2_2s', 'l2_3s', 'l2_avg', 'l2_mean_avg'):
        assert report[key] < 0.02, (key, report[key])
    assert report['versions']['packages']['rosbags']
    frames = read_frames(out / 'frames.jsonl')
    assert [f['index'] for f in frames] == list(range(6))
    for name in ('report.md', 'frames.csv', 'birdseye.png', 'l2_over_time.png'):
        assert (out / name).stat().st_size > 0
    assert list(out.glob('camera_*.png'))
    # replay.mcap holds the inputs and the graph's outputs
    with AnyReader([out / 'replay.mcap']) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts['/offemma/planner/path'] == 6
    assert counts['/offemma/planner/reasoning'] == 6
    assert counts['/pylon_camera_node/image_raw/compressed'] == 6
    assert counts['/odometry/filtered'] > 100
    assert counts.get('/offemma/segmentation/overlay/compressed', 0) >= 1
    assert counts.get('/offemma/segmentation/labels', 0) >= 1       # ids kept exact, not JPEG
    assert '/offemma/segmentation/labels/compressed' not in counts


def test_mcap_s_curve_is_not_near_zero_and_resume_does_not_duplicate(tmp_path: Path):
    bag = make_bag(tmp_path / 'scurve', BagSpec(fmt='mcap', frames=24, rate_hz=4.0,
                                                drive='s-curve', curvature=0.12, period_s=6.0,
                                                **SMALL)).path
    out = tmp_path / 'out'
    cmd = replay_cmd(bag, out, '--vp', 'off')
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    frames_file = out / 'frames.jsonl'
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            if frames_file.exists() and len(read_frames(frames_file)) >= 3:
                os.kill(proc.pid, signal.SIGINT)
                break
            time.sleep(0.05)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err[-3000:]
    first = read_frames(frames_file)
    assert 3 <= len(first) < 24
    interrupted = json.loads((out / 'report.json').read_text())
    assert interrupted['interrupted'] is True
    assert interrupted['frames_total'] == len(first)

    # without --resume the directory is refused, untouched
    refused = run_replay(cmd)
    assert refused.returncode == 2 and '--resume' in refused.stderr
    assert len(read_frames(frames_file)) == len(first)

    resumed = run_replay([*cmd, '--resume'])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    frames = read_frames(frames_file)
    assert [f['index'] for f in frames] == list(range(24))
    assert frames[:len(first)] == first
    report = json.loads((out / 'report.json').read_text())
    assert report['frames_total'] == 24
    assert report['frames_this_run'] == 24 - len(first)
    assert report['configuration']['resumed'] is True
    assert report['visual_prompt'] == 'raw'
    # the s-curve's last frames lack 3 s of truth only if the tail is short; here it is 3.5 s
    assert report['frames_no_gt'] == 0
    assert report['l2_3s'] > 0.5
    assert report['l2_avg'] > 0.3
    assert report['l2_3s'] > report['l2_1s']
