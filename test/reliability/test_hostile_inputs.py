"""Hostile inputs to the plain modules (issue 8): each must be refused or counted, never
accepted as if it were fine, and never a traceback. No ROS here; the graph-level faults are
in test_fault_injection.py."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from offemma_planner import parse_actions
from offemma_planner.backends.base import GenerationRequest
from offemma_planner.backends.kinematic import KinematicBackend
from offemma_planner.core.history import EgoHistory
from offemma_planner.core.parsing import ActionLimits, ParseFailure


def _request(speed: float, curvature: float, limits: ActionLimits | None = None
             ) -> GenerationRequest:
    history = EgoHistory(times=(-1.0, 0.0), speeds=(speed, speed),
                         curvatures=(curvature, curvature), complete=True)
    extra: dict[str, object] = {'horizon_steps': 5}
    if limits is not None:
        extra['limits'] = limits
    return GenerationRequest(system_prompt='', user_prompt='', images=(), samples=2,
                             history=history, stamp=1.0, prompt_hash='', extra=extra)


# -- item 12: the public parser is safe by default ------------------------------------------

def test_parse_actions_applies_the_safe_limits_by_default() -> None:
    huge = '[' + ', '.join(['(1e308, 0)'] * 5) + ']'
    result = parse_actions(huge, 5)
    assert result.failure is ParseFailure.OUT_OF_LIMITS
    assert 'speed' in result.detail
    assert parse_actions('[(2, 1.5)] ' * 1, 1).failure is ParseFailure.OUT_OF_LIMITS
    assert parse_actions(huge, 5, None).actions == ((1e308, 0.0),) * 5   # only when asked


# -- item 7: the kinematic baseline on a vehicle that turns tighter than the limit ----------

def test_kinematic_backend_clamps_to_the_limits_and_says_so() -> None:
    backend = KinematicBackend()
    limits = ActionLimits(max_abs_curvature=1.0)
    replies = backend.generate(_request(0.8, 2.4, limits))
    assert len(replies) == 2
    parsed = parse_actions(replies[0], 5, limits)
    assert parsed.ok, parsed.detail
    assert parsed.actions == ((0.8, 1.0),) * 5
    assert 'clamped' in replies[0] and '2.4' in replies[0]
    # the planner's own limits, not the defaults, are the ones applied
    wide = ActionLimits(max_abs_curvature=3.0)
    assert parse_actions(backend.generate(_request(0.8, -2.4, wide))[0], 5,
                         wide).actions == ((0.8, -2.4),) * 5
    # inside the limits the reply is the bare list, as before
    assert backend.generate(_request(1.0, 0.5))[0].startswith('[(1, 0.5)')


def test_kinematic_row_on_a_tight_skid_steer_turn_has_no_failures() -> None:
    """Through the whole planner: a curvature of 2 1/m is a plan, not a parse failure."""
    from offemma_planner.planning.planner import Planner
    from offemma_planner.planning.planner_config import PlannerConfig

    planner = Planner(PlannerConfig(backend='kinematic', method='zero-shot',
                                    visual_prompt='none'), KinematicBackend())
    history = EgoHistory(times=(-1.0, 0.0), speeds=(0.6, 0.6), curvatures=(2.0, 2.0),
                         complete=True)
    result = planner.plan(images=[], history=history, stamp=3.0)
    assert result.failure is None
    assert result.trajectory is not None and math.isfinite(float(result.trajectory.sum()))


# -- item 4: odometry whose stamps jump back ------------------------------------------------

def _odometry_bag(path: Path, samples: list[tuple[float, float]], frames: list[float]
                  ) -> Path:
    """A small ROS 2 bag: odometry (stamp, x) at 2 m/s along x in the order given, and
    32x20 frames at their stamps."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from offemma_msgs_py import make_header, numpy_to_image, typestore_types
    from offemma_planner.core.camera import CameraModel
    from offemma_planner.evaluation.make_bag import camera_info_msg, odometry_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    types = typestore_types(store)
    camera = CameraModel.rellis(32, 20)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        cam = writer.add_connection('/pylon_camera_node/image_raw', 'sensor_msgs/msg/Image',
                                    typestore=store)
        info = writer.add_connection('/pylon_camera_node/camera_info',
                                     'sensor_msgs/msg/CameraInfo', typestore=store)
        odom = writer.add_connection('/odometry/filtered', 'nav_msgs/msg/Odometry',
                                     typestore=store)
        log = 1
        for t, x in samples:
            msg = odometry_msg(store, make_header(types, t, 'odom'), x=x, y=0.0, yaw=0.0,
                               speed=2.0, yaw_rate=0.0)
            writer.write(odom, log, store.serialize_cdr(msg, 'nav_msgs/msg/Odometry'))
            log += 1
        for t in frames:
            header = make_header(types, t, 'camera')
            image = numpy_to_image(types, np.zeros((20, 32, 3), np.uint8), 'rgb8', header)
            writer.write(cam, log, store.serialize_cdr(image, 'sensor_msgs/msg/Image'))
            writer.write(info, log, store.serialize_cdr(camera_info_msg(store, camera, header),
                                                        'sensor_msgs/msg/CameraInfo'))
            log += 1
    return path


def test_odometry_jumping_back_is_found_and_no_frame_is_scored_across_it(tmp_path: Path
                                                                         ) -> None:
    from offemma_planner.evaluation.bags import index_bags
    from offemma_planner.evaluation.scoring import NO_GT_JUMP, Prediction, aggregate, score_frame

    # 0..10 s at 10 Hz, then the stamps restart at 4 s and run to 14 s (a clock reset), the
    # vehicle 50 m further on: sorted together, the two would zig-zag between the timelines
    first = [(i / 10, 2.0 * i / 10) for i in range(101)]
    second = [(4.0 + i / 10, 50.0 + 2.0 * i / 10) for i in range(101)]
    frames = [1.0, 2.0, 5.0, 9.0, 10.5]
    index = index_bags([_odometry_bag(tmp_path / 'jump', first + second, frames)])
    assert len(index.odometry_jumps) == 1
    jump = index.odometry_jumps[0]
    assert (jump.to_s, jump.newest_s) == pytest.approx((4.0, 10.0))
    assert jump.back_s == pytest.approx(6.0)
    warning, = index.warnings()
    assert 'jump back 6.000 s' in warning and 'from 10.000 to 4.000' in warning
    # a plan that drives on at 2 m/s is exact on the clean stretches
    plan = Prediction.from_steps([[2.0 * k, 0.0] for k in range(1, 6)], 1.0)
    records = [{**score_frame(index.odometry, t, plan), 'index': i}
               for i, t in enumerate(frames)]
    statuses = [r['status'] for r in records]
    # 1 s (window 1-4 s touches the sample before the span), 2, 5 and 9 s are spoilt; 10.5 s
    # is past the span: scored, and exact
    assert statuses == ['no_gt', 'no_gt', 'no_gt', 'no_gt', 'ok'], statuses
    assert [r['no_gt_reason'] for r in records[:4]] == [NO_GT_JUMP] * 4
    assert records[4]['l2_avg'] == pytest.approx(0.0, abs=1e-9)
    summary = aggregate(records)
    assert summary['frames_no_gt'] == 4 and summary['no_gt_reasons'] == {NO_GT_JUMP: 4}
    assert summary['failures'] == 0


def test_the_same_bag_given_twice_is_a_jump_and_parts_out_of_order_are_not(tmp_path: Path
                                                                           ) -> None:
    from offemma_planner.evaluation.bags import index_bags

    early = _odometry_bag(tmp_path / 'a', [(i / 10, i / 5) for i in range(51)], [1.0])
    late = _odometry_bag(tmp_path / 'b', [(5.1 + i / 10, 10.2 + i / 5) for i in range(50)],
                         [6.0])
    assert index_bags([late, early]).odometry_jumps == []   # split parts, any order
    twice = index_bags([early, early])
    assert len(twice.odometry_jumps) == 1
    assert twice.odometry_jumps[0].back_s == pytest.approx(5.0)
    assert twice.odometry.unreliable_in(1.0, 4.0) is not None


# -- item 11: smaller ones --------------------------------------------------------------

def test_a_corrupt_middle_line_of_frames_jsonl_keeps_the_records_after_it(tmp_path: Path
                                                                          ) -> None:
    from offemma_planner.evaluation.report import read_frames

    path = tmp_path / 'frames.jsonl'
    lines = [json.dumps({'index': i, 'status': 'ok'}).encode() + b'\n' for i in range(5)]
    lines[1] = b'{"index": 1, "sta\xff\xfe garbage\n'
    lines[3] = b'[1, 2, 3]\n'                      # JSON, but not a record
    path.write_bytes(b''.join(lines) + b'{"index": 5, "st')   # and a torn last line
    skipped: list[int] = []
    records = read_frames(path, repair=True, skipped=skipped)
    assert [r['index'] for r in records] == [0, 2, 4]
    assert skipped == [2, 4]
    assert path.read_bytes().endswith(lines[4])   # only the torn tail was cut


def test_config_errors_name_the_file_and_say_what_is_wrong(tmp_path: Path) -> None:
    from offemma_msgs_py.config import config_path, load_node_params, load_yaml

    params = tmp_path / 'params.yaml'
    params.write_bytes(b'planner_node:\n  ros__parameters:\n    model: "caf\xe9"\n')  # latin-1
    with pytest.raises(ValueError, match=r'params\.yaml: not UTF-8 text \(byte \d+: 0xe9\)'):
        load_node_params('planner_node', params)
    with pytest.raises(FileNotFoundError, match='is a directory, not a file'):
        config_path(tmp_path)
    broken = tmp_path / 'broken.yaml'
    broken.write_text('a: [1,\n', encoding='utf-8')
    with pytest.raises(ValueError, match=r'broken\.yaml: not valid YAML') as caught:
        load_yaml(broken)
    assert '\n' not in str(caught.value)


def test_a_zero_quaternion_is_no_yaw() -> None:
    from offemma_msgs_py import odometry_to_ego_state, quaternion_to_yaw, rclpy_types

    with pytest.raises(ValueError, match='not a rotation'):
        quaternion_to_yaw(0.0, 0.0, 0.0, 0.0)
    # a quaternion that is not unit length still means its rotation
    assert quaternion_to_yaw(0.0, 0.0, 2 * math.sin(0.4), 2 * math.cos(0.4)) == \
        pytest.approx(0.8)
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.stamp.sec = 7
    msg.pose.pose.orientation.w = 0.0
    with pytest.raises(ValueError, match=r't=7\.000: orientation quaternion'):
        odometry_to_ego_state(msg)
    assert rclpy_types() is not None


def test_a_bad_frame_image_carries_its_reason_downstream() -> None:
    from std_msgs.msg import Header

    from offemma_msgs_py import ImageConversionError, image_to_rgb, rclpy_types
    from offemma_msgs_py.image import bad_frame_image, bad_frame_reason

    marker = bad_frame_image(rclpy_types(), Header(frame_id='cam'), 'segment_node: truncated')
    assert bad_frame_reason(marker) == 'segment_node: truncated'
    with pytest.raises(ImageConversionError, match='segment_node: truncated'):
        image_to_rgb(marker)
    assert marker.header.frame_id == 'cam' and (marker.width, marker.height) == (0, 0)


# -- item 8: what a killed replay leaves behind -----------------------------------------

def test_a_killed_replays_recording_dir_is_cleared_and_its_mcap_kept(tmp_path: Path) -> None:
    from offemma_planner.replay.recorder import McapRecorder

    dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)   # a process that has exited
    stale = tmp_path / f'.replay-mcap.{pid}.abc' / 'replay'
    stale.mkdir(parents=True)
    (stale / 'replay.mcap').write_bytes(b'\x89MCAP0\r\n partial')
    legacy = tmp_path / '.replay-mcap.x1y2z3'   # left by a version without the pid
    legacy.mkdir()
    recorder = McapRecorder(tmp_path / 'replay.mcap', 'none')
    try:
        assert recorder.salvaged == [tmp_path / f'replay.unfinished-{pid}.mcap']
        assert recorder.salvaged[0].read_bytes().startswith(b'\x89MCAP0')
        left = sorted(p.name for p in tmp_path.glob('.replay-mcap.*'))
        assert left == [recorder._workdir.name], left   # only this recorder's own
        # a live recorder's directory is never touched by another one
        other = McapRecorder(tmp_path / 'replay.part1.mcap', 'none')
        assert recorder._workdir.is_dir() and other.salvaged == []
        other.close()
    finally:
        recorder.close()
    assert not list(tmp_path.glob('.replay-mcap.*'))


# -- item 10: a model server's body nested 10,000 deep ---------------------------------

def test_a_deeply_nested_server_reply_is_one_line_not_a_traceback(
        caplog: pytest.LogCaptureFixture) -> None:
    import logging
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from offemma_planner.backends.openai_backend import OpenAIBackend
    from offemma_planner.planning.planner import Planner
    from offemma_planner.planning.planner_config import PlannerConfig

    body = b'{"choices": ' + b'[' * 10_000 + b']' * 10_000 + b'}'

    class Deep(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            self.rfile.read(int(self.headers.get('Content-Length', '0')))
            self.send_response(200)
            self.send_header('Content-Type', 'application/json')
            self.send_header('Content-Length', str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(('127.0.0.1', 0), Deep)
    threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True).start()
    try:
        backend = OpenAIBackend(f'http://127.0.0.1:{server.server_address[1]}/v1', 'm',
                                timeout_s=5.0, retries=0)
        planner = Planner(PlannerConfig(backend='openai', method='zero-shot',
                                        visual_prompt='none'), backend)
        history = EgoHistory(times=(-1.0, 0.0), speeds=(1.0, 1.0), curvatures=(0.0, 0.0),
                             complete=True)
        with caplog.at_level(logging.DEBUG):
            result = planner.plan(images=[], history=history, stamp=1.0)
    finally:
        server.shutdown()
        server.server_close()
    assert str(result.failure).startswith('backend_error: '), result.failure
    assert 'nested' in str(result.failure) or 'recursion' in str(result.failure)
    assert '\n' not in str(result.failure)
    assert not any(r.exc_info for r in caplog.records), [r.getMessage() for r in caplog.records]
    assert all('Traceback' not in r.getMessage() for r in caplog.records)


# -- item 9: scoring settings that cannot score ----------------------------------------

@pytest.mark.parametrize(('horizons', 'failure_l2', 'message'), [
    ((), 10.0, 'horizons_s is empty'), ((1.0, -2.0), 10.0, 'positive seconds'),
    ((1.0, math.nan), 10.0, 'positive seconds'), ((1.0, 1.0), 10.0, 'twice'),
    ((1.0,), 0.0, 'failure_l2_m'), ((1.0,), math.inf, 'failure_l2_m')])
def test_scoring_config_refuses_what_cannot_score(horizons: tuple[float, ...],
                                                  failure_l2: float, message: str) -> None:
    from offemma_planner.evaluation.scoring import ScoringConfig

    with pytest.raises(ValueError, match=message):
        ScoringConfig(horizons=horizons, failure_l2_m=failure_l2)


def test_failure_kinds_count_reasons_that_differ_only_in_detail() -> None:
    from offemma_planner.evaluation.scoring import aggregate

    records = [{'index': i, 'status': 'failure', 'failure': f} for i, f in enumerate(
        ['bad_image: image has zero size (0x0)', 'bad_image: truncated image data',
         'timeout', 'no_valid_chain: no_list x5'])]
    summary = aggregate(records)
    assert summary['failure_kinds'] == {'bad_image': 2, 'no_valid_chain': 1, 'timeout': 1}
    assert len(summary['failure_reasons']) == 4


def test_a_broken_camera_frame_is_recorded_as_it_came(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import Image

    from offemma_msgs_py import numpy_to_image, rclpy_types
    from offemma_msgs_py.image import bad_frame_image
    from offemma_planner.replay.recorder import McapRecorder

    types = rclpy_types()
    good = numpy_to_image(types, np.zeros((4, 6, 3), np.uint8), 'rgb8', types.Header())
    empty = Image(height=0, width=0, encoding='rgb8', step=0)
    marker = bad_frame_image(types, types.Header(), 'segment_node: no pixels')
    recorder = McapRecorder(tmp_path / 'replay.mcap', 'jpeg')
    for i, msg in enumerate((good, empty, marker)):
        recorder.write('/cam', msg, i + 1)
    assert recorder.close() == tmp_path / 'replay.mcap'
    with AnyReader([tmp_path / 'replay.mcap']) as reader:
        kept = [(c.topic, c.msgtype) for c, _, _ in reader.messages()]
    assert kept == [('/cam/compressed', 'sensor_msgs/msg/CompressedImage'),
                    ('/cam', 'sensor_msgs/msg/Image'), ('/cam', 'sensor_msgs/msg/Image')]


def test_segment_parameters_are_checked_against_their_table() -> None:
    from offemma_segment.segment_params import unknown_parameters, value_problem

    assert unknown_parameters({'stage2.clusterz': 3, 'use_sim_time': True,
                               'qos_overrides./x.depth': 1, 'work_width': 8}) == \
        ['stage2.clusterz']
    assert value_problem('work_width', 640) is None
    assert 'out of range' in str(value_problem('stage2.clusters', 99))
    assert 'takes an integer' in str(value_problem('stage2.clusters', 'four'))
    assert 'not one of' in str(value_problem('image_transport', 'theora'))
    assert 'not one of' in str(value_problem('stage1.backend', 'magic'))
    assert value_problem('overlay.alpha', 1) is None   # an int where a float is declared


# -- items 6, 11: offemma-graph checks what it is given before starting anything -------

@pytest.mark.parametrize(('argv', 'expected'), [
    (['--set', 'planner_node:method=telepathy'], "method = 'telepathy' is not one of"),
    (['--set', 'planner_node:samples=0'], 'samples = 0 outside'),
    (['--set', 'planner_node:history.wait_s=-1'], 'history.wait_s'),
    (['--set', 'segment_node:stage2.clusterz=3'],
     "segment_node has no parameter 'stage2.clusterz'"),
    (['--set', 'segment_node:stage2.clusters=99'], 'stage2.clusters = 99 is out of range'),
    (['--set', 'segment_node:image_transport=theora'], "'theora' is not one of raw, compressed"),
    (['--set', 'segment_node:opencv_threads=-1'], 'opencv_threads = -1 is out of range'),
    (['--set', 'segment_node:opencv_threads=two'], "'opencv_threads' takes an integer, got 'two'"),
    # issue 28 item 8: values the range check of the planner core alone let through
    (['--set', 'planner_node:max_in_flight=0'], 'max_in_flight = 0 outside'),
    (['--set', 'planner_node:max_in_flight=300'], 'max_in_flight = 300 outside'),
    (['--set', 'planner_node:guard.file=/nonexistent.yaml'], 'guard.file'),
    (['--backend', 'openai', '--set', 'planner_node:openai.base_url=[]'],
     'openai base_url is empty'),
    (['--backend', 'openai', '--set', 'planner_node:openai.base_url=[ftp://example.org/v1]'],
     "'ftp://example.org/v1' is not an http(s) URL"),
    (['--backend', 'openai', '--set',
      'planner_node:openai.base_url=[http://127.0.0.1:8000/v1, http://127.0.0.1:8000/v1/]'],
     'names a server twice'),
])
def test_graph_refuses_values_its_nodes_would_refuse(
        argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]) -> None:
    from offemma_planner.launcher.graph import EXIT_USAGE, main

    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err
    assert expected in err and err.count('\n') == 1, err


def test_graph_says_a_params_directory_is_no_file(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from offemma_planner.launcher.graph import EXIT_USAGE, main

    assert main(['--params', str(tmp_path)]) == EXIT_USAGE
    assert 'is a directory, not a file' in capsys.readouterr().err


def test_graph_does_not_start_for_a_parent_that_is_gone() -> None:
    # its own process: the death signal it sets must not land on this test process
    result = subprocess.run([sys.executable, '-m', 'offemma_planner.launcher.graph', '--parent-pid',
                             str(os.getpid() + 1_000_000)], capture_output=True, text=True,
                            timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    assert 'is gone; not starting' in result.stderr


# -- items 5, 9, 11: the replay's command line, refused before any graph starts ---------

@pytest.fixture
def replay_main() -> Iterator[Callable[..., tuple[int, str]]]:
    """offemma-replay's main in this process (it installs a SIGTERM handler: restored)."""
    import contextlib
    import io
    import signal

    from offemma_planner.replay.cli import main

    previous = signal.getsignal(signal.SIGTERM)

    def run(*argv: str) -> tuple[int, str]:
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            status = main([*argv, '--backend', 'kinematic', '--no-progress'])
        return status, err.getvalue()

    try:
        yield run
    finally:
        signal.signal(signal.SIGTERM, previous)


@pytest.fixture(scope='module')
def tiny_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _odometry_bag(tmp_path_factory.mktemp('tiny') / 'bag',
                         [(i / 10, i / 5) for i in range(60)], [1.0, 2.0])


def test_an_unusable_out_is_one_line_and_exit_2(tiny_bag: Path, tmp_path: Path,
                                               replay_main: Callable[..., tuple[int, str]]
                                               ) -> None:
    a_file = tmp_path / 'a_file'
    a_file.write_text('x')
    for out, expected in ((a_file, 'exists and is not a directory'),
                          (a_file / 'below', 'is not a directory')):
        status, err = replay_main(str(tiny_bag), '--out', str(out))
        assert status == 2, err
        assert expected in err and 'Traceback' not in err and err.count('\n') == 1, err


def test_a_corrupt_run_json_on_resume_is_one_line_and_exit_2(
        tiny_bag: Path, tmp_path: Path, replay_main: Callable[..., tuple[int, str]]) -> None:
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'frames.jsonl').write_text('')
    (out / 'run.json').write_bytes(b'{"identity": {"bags": [\xff')
    status, err = replay_main(str(tiny_bag), '--out', str(out), '--resume')
    assert status == 2, err
    assert 'run.json: not a run file' in err and 'Traceback' not in err, err


def test_a_kinematic_row_never_names_the_configured_model() -> None:
    from offemma_planner.replay.job import Prepared

    job = Prepared(run=None, out=Path('.'), planner={'backend': 'kinematic',  # type: ignore[arg-type]
                                                     'model': 'Qwen/Qwen2.5-VL-7B-Instruct'},
                   identity={}, selected=[], previous=[], keep_rgb=set(),
                   camera=None)  # type: ignore[arg-type]
    assert job.run_info['model'] == KinematicBackend.model


@pytest.mark.parametrize(('argv', 'expected'), [
    (('--timeout', '-5'), '--timeout must be more than 0 seconds'),
    (('--timeout', '0'), '--timeout must be more than 0 seconds'),
    (('--timeout', 'nan'), '--timeout must be more than 0 seconds'),
    (('--rate-factor', '-1'), '--rate-factor must be more than 0 times real time'),
    (('--startup-timeout', '0'), '--startup-timeout must be more than 0'),
])
def test_numeric_options_are_checked_up_front(
        argv: tuple[str, ...], expected: str, tiny_bag: Path, tmp_path: Path,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    status, err = replay_main(str(tiny_bag), '--out', str(tmp_path / 'out'), *argv)
    assert status == 2 and expected in err, err
    assert not (tmp_path / 'out').exists()


def test_empty_horizons_in_a_replay_config_are_refused_up_front(
        tiny_bag: Path, tmp_path: Path, replay_main: Callable[..., tuple[int, str]]) -> None:
    config = tmp_path / 'replay.yaml'
    config.write_text('scoring:\n  horizons_s: []\n', encoding='utf-8')
    status, err = replay_main(str(tiny_bag), '--out', str(tmp_path / 'out'),
                              '--replay-config', str(config))
    assert status == 2 and 'horizons_s is empty' in err, err
    assert not (tmp_path / 'out').exists()


def test_odometry_jumps_are_warned_with_time_and_size(
        tmp_path: Path, replay_main: Callable[..., tuple[int, str]]) -> None:
    bag = _odometry_bag(tmp_path / 'jump', [(i / 10, i / 5) for i in range(60)]
                        + [(2.0 + i / 10, 30 + i / 5) for i in range(60)], [1.0])
    (tmp_path / 'blocker').write_text('')   # the warning comes before --out is refused
    status, err = replay_main(str(bag), '--out', str(tmp_path / 'blocker'))
    assert status == 2
    assert 'stamps jump back 3.900 s (from 5.900 to 2.000)' in err, err


@pytest.mark.parametrize(('argv', 'expected'), [
    (('--set', 'planner_node:method=telepathy'), "method = 'telepathy' is not one of"),
    (('--set', 'planner_node:generation.temperature=-2'), 'generation.temperature'),
    (('--set', 'segment_node:overlay.alpha=7'), 'overlay.alpha = 7'),
])
def test_replay_checks_set_values_before_anything_runs(
        argv: tuple[str, ...], expected: str, tiny_bag: Path, tmp_path: Path,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    status, err = replay_main(str(tiny_bag), '--out', str(tmp_path / 'out'), *argv)
    assert status == 2 and expected in err and err.count('\n') == 1, err
    assert not (tmp_path / 'out').exists()


# -- issue 28 items 3 and 9: suites, shards and outputs that cannot be ---------------------

def test_a_suite_is_not_sharded(tmp_path: Path, replay_main: Callable[..., tuple[int, str]]
                                ) -> None:
    status, err = replay_main('--suite', str(tmp_path / 'manifest.yaml'), '--shard', '0/2',
                              '--out', str(tmp_path / 'out'))
    assert status == 2 and '--suite with --shard' in err and err.count('\n') == 1, err
    assert not (tmp_path / 'out').exists()


def test_outputs_that_cannot_be_written_are_one_line_and_exit_2(
        tiny_bag: Path, tmp_path: Path, replay_main: Callable[..., tuple[int, str]]) -> None:
    """A file as a suite's --out or as --merge's OUT, and a directory where even root cannot
    create one (/proc: os.access says yes to root, mkdir says no)."""
    a_file = tmp_path / 'a_file'
    a_file.write_text('x')
    attempts = [('--suite', str(tmp_path / 'manifest.yaml'), '--out', str(a_file)),
                ('--merge', str(a_file), str(tmp_path)),
                ('--merge', str(a_file / 'below'), str(tmp_path)),
                (str(tiny_bag), '--out', '/proc/offemma-cannot-be-here/x')]
    for argv in attempts:
        status, err = replay_main(*argv)
        assert status == 2, (argv, err)
        assert 'Traceback' not in err and err.count('\n') == 1, (argv, err)


# -- issue 28 item 1: one replay a domain, whatever the namespaces --------------------------

def _pretend(tmp_path: Path, program: str, *argv: str) -> subprocess.Popen[bytes]:
    """A process whose command line reads like an OFF-EMMA program (its script is named so)
    but only sleeps: what /proc shows of a running one, without starting a graph."""
    script = tmp_path / program
    script.write_text('import time\ntime.sleep(60)\n')
    proc = subprocess.Popen([sys.executable, str(script), *argv])
    cmdline = Path(f'/proc/{proc.pid}/cmdline')
    deadline = time.monotonic() + 10
    while str(script).encode() not in cmdline.read_bytes() and time.monotonic() < deadline:
        time.sleep(0.01)   # until exec: before it /proc shows the parent's command line
    return proc


@pytest.mark.parametrize(('program', 'argv', 'expected'), [
    ('offemma-replay', ('bag', '--namespace', 'car0'), 'another replay already runs'),
    ('offemma-graph', ('--namespace', 'car0', '--use-sim-time'),
     'an OFF-EMMA graph already runs'),
])
def test_a_second_replay_in_the_domain_is_refused_whatever_its_namespace(
        program: str, argv: tuple[str, ...], expected: str, tiny_bag: Path, tmp_path: Path,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    other = _pretend(tmp_path, program, *argv)
    try:
        status, err = replay_main(str(tiny_bag), '--namespace', 'car1',
                                  '--out', str(tmp_path / 'out'))
    finally:
        other.kill()
        other.wait(10)
    assert status == 2 and expected in err and err.count('\n') == 1, err
    assert f'pid {other.pid} ({program} in /car0)' in err
    assert not (tmp_path / 'out' / 'frames.jsonl').exists()


def test_a_replay_in_another_domain_is_no_obstacle(tmp_path: Path) -> None:
    from offemma_planner.replay.graph_process import replays_running

    other = _pretend(tmp_path, 'offemma-replay', 'bag')
    try:
        domain = os.environ.get('ROS_DOMAIN_ID', '0')
        here = {**os.environ}
        elsewhere = {**os.environ, 'ROS_DOMAIN_ID': str((int(domain) % 100) + 101)}
        assert f'pid {other.pid} (offemma-replay)' in replays_running(here)
        assert f'pid {other.pid} (offemma-replay)' not in replays_running(elsewhere)
    finally:
        other.kill()
        other.wait(10)


@pytest.mark.parametrize(('argv', 'expected'), [
    (('--in-flight', '1000'), 'max_in_flight = 1000 outside'),
    (('--set', 'planner_node:max_in_flight=0'), 'max_in_flight = 0 outside'),
    (('--set', 'planner_node:guard.file=/nonexistent.yaml'), 'guard.file'),
    (('--set', 'planner_node:openai.base_url=[]', '--set', 'planner_node:backend=openai'),
     'openai base_url is empty'),
])
def test_replay_refuses_values_that_would_kill_its_graph(
        argv: tuple[str, ...], expected: str, tiny_bag: Path, tmp_path: Path,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    """Refused in one line, exit 2, before any node starts (they used to end the graph and
    leave a 0-frame report naming a model that never ran)."""
    status, err = replay_main(str(tiny_bag), '--out', str(tmp_path / 'out'), *argv)
    assert status == 2 and expected in err and err.count('\n') == 1, err
    assert not (tmp_path / 'out').exists()


def test_a_replay_under_timeout_is_not_taken_for_another(tmp_path: Path) -> None:
    """`timeout 600 offemma-replay ...`: the timeout process's command line names
    offemma-replay too, but it is this replay's parent, not a second replay."""
    probe = ('from offemma_planner.replay.graph_process import replays_running; '
             'print(replays_running())')
    script = tmp_path / 'offemma-replay'
    script.write_text(f'{probe}\n')
    result = subprocess.run(['timeout', '60', sys.executable, str(script)],
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]'


# -- issue 28 items 4, 5, 6: hand-edited manifests and a case bag damaged during a suite ----

@pytest.fixture(scope='module')
def scenario_suite(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A built suite of three cases (one of each type), 8 frames each."""
    from offemma_planner.evaluation.make_bag import BagSpec, make_bag
    from offemma_planner.scenario.cli import main as scenario_main

    root = tmp_path_factory.mktemp('hostile_suite')
    bag = make_bag(root / 'arc.bag', BagSpec(fmt='ros1', frames=20, compression='lz4',
                                             width=240, height=150, seed=3)).path
    assert scenario_main(['build', str(root / 'suite'), '--from', str(bag),
                          '--cases-per-type', '1', '--seed', '7', '--warmup', '0']) == 0
    return root / 'suite'


def _edited_suite(suite: Path, folder: Path, edit: Callable[[dict], object]) -> Path:
    """A copy of the suite (its bags linked) whose manifest is edited by hand."""
    import yaml

    data = yaml.safe_load((suite / 'manifest.yaml').read_text())
    folder.mkdir(parents=True)
    for case in data['cases']:
        (folder / case['bag']).symlink_to(suite / case['bag'])
    edit(data)
    (folder / 'manifest.yaml').write_text(yaml.safe_dump(data, sort_keys=False))
    return folder / 'manifest.yaml'


def _case(n: int, key: str, value: object) -> Callable[[dict], object]:
    return lambda data: data['cases'][n].update({key: value})


def _obstacle(n: int, key: str, value: object) -> Callable[[dict], object]:
    return lambda data: data['cases'][n]['obstacle'].update({key: value})


@pytest.mark.parametrize(('edit', 'expected'), [
    (_case(0, 'case_id', '../../escaped_case'), 'must be a plain name'),
    (_case(0, 'case_id', '/tmp/escaped_case'), 'must be a plain name'),
    (_case(0, 'case_id', '..'), 'must be a plain name'),
    (lambda d: d['settings']['vehicle'].update(margin_m=math.nan), 'margin_m must be a finite'),
    (lambda d: d['settings']['success'].update(step_s=1e-10), 'step_s at least 0.001 s'),
    (lambda d: d['settings']['success'].update(horizon_s=True), 'horizon_s must be a number'),
    (lambda d: d['settings']['case'].update(frames=7.5), 'case.frames must be an integer'),
    (_case(0, 'decision_frames', [0.9, 7.5]), 'decision_frames must be an integer'),
    (_case(0, 'decision_frames', [8]), 'decision_frames must be 0 to 7'),
    (_obstacle(0, 'x', True), 'obstacle x must be a number'),
    (_obstacle(0, 'height', 1e12), 'obstacle height must be in'),
    (_obstacle(2, 'onset', math.nan), 'obstacle onset must be finite'),
    (_case(0, 'seed', 1.5), 'seed must be an integer'),
    (_case(0, 'frames', True), 'frames must be an integer'),
    (lambda d: d['camera_mount'].update(x=math.inf), 'camera_mount must map'),
])
def test_a_hand_edited_manifest_is_refused_at_load_in_one_line(
        edit: Callable[[dict], object], expected: str, scenario_suite: Path, tmp_path: Path,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    """Refused before any case runs, exit 2, nothing written (a `../../` case id used to be
    written outside --out; NaN and a 1e-10 s step crashed the suite at its end)."""
    manifest = _edited_suite(scenario_suite, tmp_path / 'suite', edit)
    out = tmp_path / 'runs' / 'out'
    status, err = replay_main('--suite', str(manifest), '--out', str(out))
    assert status == 2 and expected in err and err.count('\n') == 1, err
    assert 'Traceback' not in err
    assert not (tmp_path / 'escaped_case').exists() and not Path('/tmp/escaped_case').exists()
    assert not (out / 'cases').exists()


def test_a_manifest_whose_frames_differ_from_the_bag_is_refused(
        scenario_suite: Path, tmp_path: Path,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    manifest = _edited_suite(scenario_suite, tmp_path / 'suite', _case(1, 'frames', 9))
    status, err = replay_main('--suite', str(manifest), '--out', str(tmp_path / 'out'))
    assert status == 2 and err.count('\n') == 1, err
    assert 'case dynamic_000: its bag has 8 camera frames, the manifest says 9' in err, err


def test_a_case_bag_damaged_during_a_suite_fails_that_case_and_the_suite_goes_on(
        scenario_suite: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        replay_main: Callable[..., tuple[int, str]]) -> None:
    """The first case's replay truncates the second case's bag (a disk error, a copy still
    being written); the second case's replay then reads it as a replay does. The suite ends
    with its report, naming the failed case and why, and the third case replayed."""
    import shutil

    from offemma_planner.evaluation import report as rep
    from offemma_planner.evaluation.bags import iter_frames
    from offemma_planner.replay import suite as replay_suite

    suite = tmp_path / 'suite'
    shutil.copytree(scenario_suite, suite)
    replayed = []

    def fake_replay_one(settings, spec, out, index, shared=None):
        out.mkdir(parents=True, exist_ok=True)
        (out / rep.FRAMES_FILE).write_text('')
        if not replayed:
            damaged = suite / 'dynamic_000.bag'
            os.truncate(damaged, damaged.stat().st_size // 2)
        for _ in iter_frames(index, {f.index for f in index.frames}):
            pass
        replayed.append(spec.name)
        return 0, None, {}

    monkeypatch.setattr(replay_suite, 'replay_one', fake_replay_one)
    out = tmp_path / 'out'
    status, err = replay_main('--suite', str(suite / 'manifest.yaml'), '--out', str(out))
    assert status == 1, err
    assert 'Traceback' not in err and 'case dynamic_000 failed: its bag cannot be read' in err
    assert replayed == ['static_000', 'sudden_000']
    report = json.loads((out / 'report.json').read_text())
    assert [c['case_id'] for c in report['failed_cases']] == ['dynamic_000']
    assert 'cannot be read' in report['failed_cases'][0]['reason']
    assert report['cases_run'] == 3 and report['complete'] is False
    assert 'Case dynamic_000 failed: its bag cannot be read' in (out / 'report.md').read_text()
