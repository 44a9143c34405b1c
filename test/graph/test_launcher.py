"""offemma-graph: command line, parameter resolution, and the process lifecycle.

The process tests run the real launcher: both nodes with the visual prompt between them,
a clean stop on SIGINT/SIGTERM, and a dying node taking the graph down with an exit status
that names it.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
import yaml
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import Image
from std_msgs.msg import String

from offemma_msgs_py import decode_reasoning, path_to_trajectory
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS
from offemma_planner.launcher import graph as launcher
from offemma_planner.launcher.transport import check_dds_profile

from .conftest import (
    GraphProcess,
    RosProbe,
    header_stamp,
    plan_until_answered,
    planned_record_stamp,
    record_stamp,
)

REPO = Path(__file__).resolve().parents[2]
PARAMS = REPO / 'config' / 'offemma.params.yaml'


# -- command line and parameters (no processes) ----------------------------------------

def test_parse_set_accepts_node_name_value() -> None:
    assert launcher.parse_set('planner_node:samples=7') == ('planner_node', 'samples', '7')
    assert launcher.parse_set('segment_node:stage2.enabled=false') == (
        'segment_node', 'stage2.enabled', 'false')
    assert launcher.parse_set('planner_node:record.path=') == ('planner_node', 'record.path', '')


@pytest.mark.parametrize('text', ['samples=7', 'planner_node:samples', 'nobody:samples=1',
                                  ':samples=1', 'planner_node:=1', 'planner_node:a b=1',
                                  'planner_node:x=[1, 2'])
def test_parse_set_rejects_malformed(text: str) -> None:
    with pytest.raises(launcher.UsageError):
        launcher.parse_set(text)


@pytest.mark.parametrize('text', ['/a', '/a:=', ':=/b', '/a=/b'])
def test_parse_remap_rejects_malformed(text: str) -> None:
    with pytest.raises(launcher.UsageError):
        launcher.parse_remap(text)


@pytest.mark.parametrize('namespace', ['car 1', '1car', 'fleet/car-1', 'a//b'])
def test_bad_namespace_is_a_usage_error(namespace: str) -> None:
    with pytest.raises(launcher.UsageError):
        launcher.check_namespace(namespace)


@pytest.mark.parametrize('namespace', ['', '/', 'car1', '/fleet/car_1/'])
def test_good_namespaces_pass(namespace: str) -> None:
    assert launcher.check_namespace(namespace) == namespace


def test_broken_params_file_is_a_usage_error(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / 'broken.yaml'
    broken.write_text('planner_node: [unclosed\n')
    assert launcher.main(['--params', str(broken)]) == launcher.EXIT_USAGE
    assert 'broken.yaml' in capsys.readouterr().err
    listing = tmp_path / 'list.yaml'
    listing.write_text('- 1\n- 2\n')
    assert launcher.main(['--params', str(listing)]) == launcher.EXIT_USAGE


def test_node_params_follow_namespace_sets_and_types(tmp_path: Path) -> None:
    params = tmp_path / 'p.yaml'
    params.write_text(yaml.safe_dump({
        'planner_node': {'ros__parameters': {'samples': 5, 'history': {'wait_s': 1}}},
        '/robot/planner_node': {'ros__parameters': {'samples': 9}},
    }))
    sets = [launcher.parse_set('planner_node:generation.top_p=1'),
            launcher.parse_set('planner_node:fusion.eps=1e-3'),
            launcher.parse_set('planner_node:model=llama3:8b'),
            launcher.parse_set('segment_node:stage2.clusters=3')]
    resolved = launcher.build_node_params('planner_node', params, 'robot', sets=sets,
                                          use_sim_time=True, backend='openai')
    assert resolved['samples'] == 9                 # the fully qualified section wins
    assert resolved['history.wait_s'] == 1.0 and isinstance(resolved['history.wait_s'], float)
    assert resolved['generation.top_p'] == 1.0 and isinstance(resolved['generation.top_p'],
                                                              float)
    assert resolved['fusion.eps'] == 1e-3
    assert resolved['model'] == 'llama3:8b'
    assert resolved['backend'] == 'openai'
    assert resolved['use_sim_time'] is True
    assert 'stage2.clusters' not in resolved
    other = launcher.build_node_params('planner_node', params, '', sets=[])
    assert other['samples'] == 5


def test_node_params_refuse_unknown_and_mistyped(tmp_path: Path) -> None:
    with pytest.raises(launcher.UsageError, match='no parameter'):
        launcher.build_node_params('planner_node', PARAMS, '',
                                   sets=[launcher.parse_set('planner_node:sample=3')])
    with pytest.raises(launcher.UsageError, match='samples'):
        launcher.build_node_params('planner_node', PARAMS, '',
                                   sets=[launcher.parse_set('planner_node:samples=many')])
    typo = tmp_path / 'typo.yaml'
    typo.write_text('planner_node:\n  ros__parameters:\n    smaples: 3\n')
    with pytest.raises(launcher.UsageError, match='smaples'):
        launcher.build_node_params('planner_node', typo, '')


def test_shipped_params_file_resolves_for_both_nodes() -> None:
    planner = launcher.build_node_params('planner_node', PARAMS, '')
    assert planner['backend'] and planner['visual_prompt'] == 'overlay'
    segment = launcher.build_node_params('segment_node', PARAMS, 'ns')
    assert segment['image_topic'] == '/pylon_camera_node/image_raw'


def test_node_command_passes_ros_args(tmp_path: Path) -> None:
    argv = launcher.node_command(launcher.NODES[1], tmp_path / 'p.yaml', '/veh/',
                                 ['/a:=/b'], 'debug')
    ros = argv[argv.index('--ros-args'):]
    assert ros == ['--ros-args', '--params-file', str(tmp_path / 'p.yaml'),
                   '-r', '__ns:=/veh', '-r', '/a:=/b', '--log-level', 'debug']


def test_missing_params_file_and_bad_set_are_usage_errors(capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    assert launcher.main(['--params', 'no/such/file.yaml']) == launcher.EXIT_USAGE
    assert 'no/such/file.yaml' in capsys.readouterr().err
    assert launcher.main(['--set', 'planner_node']) == launcher.EXIT_USAGE
    assert 'NODE:NAME=VALUE' in capsys.readouterr().err


def test_children_get_the_shared_memory_profile(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    env = launcher.child_environment()
    assert Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']).name == 'fastdds_shm.xml'
    assert Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']).is_file()
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/mine.xml')
    assert launcher.child_environment()['FASTRTPS_DEFAULT_PROFILES_FILE'] == '/mine.xml'


def test_discovery_beyond_the_host_gets_the_network_profile() -> None:
    """Shared memory alone with SUBNET discovery corrupted raw frames: never combine them."""
    for discovery in ('SUBNET', 'system_default'):
        extra = launcher.transport_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery})
        assert Path(extra['FASTRTPS_DEFAULT_PROFILES_FILE']).name == 'fastdds_udp.xml'
        assert 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in extra
    for discovery in ('', 'LOCALHOST'):
        extra = launcher.transport_environment({'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery})
        assert Path(extra['FASTRTPS_DEFAULT_PROFILES_FILE']).name == 'fastdds_shm.xml'
        assert extra['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert launcher.transport_environment({'FASTDDS_DEFAULT_PROFILES_FILE': '/x.xml'}) == {}


def test_the_launcher_leaves_the_discovery_range_as_the_environment_has_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Unset (Jazzy's SUBNET) is not pinned to LOCALHOST: a camera driver or nav2 on another
    computer of the vehicle must see the nodes; they get the UDP profile, which reaches it."""
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    for discovery in (None, 'SUBNET'):
        if discovery is None:
            monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE')
        else:
            monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', discovery)
        env = launcher.child_environment()
        assert env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == discovery
        assert Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']).name == 'fastdds_udp.xml'
    assert Path(launcher.child_environment('shm')['FASTRTPS_DEFAULT_PROFILES_FILE']).name == \
        'fastdds_shm.xml'
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in launcher.child_environment('none')


def test_a_dds_profile_that_is_not_there_is_refused_before_any_node_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Fast DDS would only log that it cannot load the file and go on with its defaults."""
    assert launcher.main(['--dds-profile', str(tmp_path / 'no.xml')]) == launcher.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'nor a Fast DDS profile file that exists' in err, err
    mine = tmp_path / 'mine.xml'
    mine.write_text('<profiles/>')
    for ok in ('auto', 'shm', 'udp', 'none', str(mine)):
        assert check_dds_profile(ok) == ok


def test_no_profile_where_the_install_lacks_it(monkeypatch: pytest.MonkeyPatch,
                                               tmp_path: Path) -> None:
    (tmp_path / 'legend.yaml').write_text('labels: []\n')
    monkeypatch.setenv('OFFEMMA_CONFIG_DIR', str(tmp_path))
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    monkeypatch.delenv('FASTDDS_DEFAULT_PROFILES_FILE', raising=False)
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in launcher.child_environment()


# -- processes -------------------------------------------------------------------------

def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead too
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().split(')')[-1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def _wait_gone(pid: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while _alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.ros
@pytest.mark.slow
def test_full_graph_camera_to_path_then_a_dying_node_stops_it(probe: RosProbe) -> None:
    """segment_node -> overlay -> planner_node -> Path; then SIGKILL the segment_node."""
    graph = GraphProcess(['--backend', 'kinematic', '--set', 'planner_node:samples=2',
                          '--set', 'planner_node:path_frame=base',
                          '--set', 'planner_node:input_qos=reliable',
                          '--set', 'planner_node:history.wait_s=1.5',
                          '--set', 'segment_node:stage2.enabled=false'])
    try:
        graph.wait_ready()
        segment_pid = graph.child_pid('segment_node')
        planner_pid = graph.child_pid('planner_node')
        camera = probe.publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
        odom = probe.publisher(Odometry, '/odometry/filtered', ODOMETRY_QOS)
        paths = probe.collect(PathMsg, 'offemma/planner/path', PLAN_QOS)
        records = probe.collect(String, 'offemma/planner/reasoning', PLAN_QOS)
        probe.wait_matched(camera, odom, paths, records)
        # the path planned on the overlay of a camera frame
        _, (path, record_msg) = plan_until_answered(
            camera, odom, 16.0, (paths, header_stamp), (records, record_stamp), speed=1.5)
        assert path_to_trajectory(path)[-1] == pytest.approx([7.5, 0.0], abs=0.05)
        record = decode_reasoning(record_msg.data)
        assert record['node']['visual_prompt'] == 'overlay'

        os.kill(segment_pid, signal.SIGKILL)
        rc = graph.process.wait(timeout=30)
        assert rc == launcher.EXIT_CODES['segment_node'] + 1, '\n'.join(graph.lines[-20:])
        assert any('segment_node killed by SIGKILL' in line for line in graph.lines)
        assert _wait_gone(planner_pid), 'planner_node outlived the launcher'
    finally:
        graph.kill()


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize(('sig', 'prompt'), [(signal.SIGINT, 'raw'), (signal.SIGTERM, 'none')])
def test_signal_stops_everything_with_exit_0(probe: RosProbe, sig: int, prompt: str) -> None:
    """Plans one camera frame (raw image, or none: text only on the camera's stamps), then
    a signal to the launcher stops the node and the launcher with status 0."""
    # the camera read RELIABLE: this test's frames come from a participant on Fast DDS's
    # default transports (this process), whose BEST_EFFORT frames a loaded machine drops
    graph = GraphProcess(['--no-segment', '--set', f'planner_node:visual_prompt={prompt}',
                          '--set', 'planner_node:input_qos=reliable',
                          '--set', 'planner_node:history.wait_s=1.5',
                          '--set', 'planner_node:samples=1', '--namespace', f'sig_{prompt}'])
    try:
        graph.wait_ready()
        pid = graph.child_pid('planner_node')
        camera = probe.publisher(Image, '/pylon_camera_node/image_raw', IMAGE_QOS)
        odom = probe.publisher(Odometry, '/odometry/filtered', ODOMETRY_QOS)
        records = probe.collect(String, f'/sig_{prompt}/offemma/planner/reasoning', PLAN_QOS)
        probe.wait_matched(camera, odom, records)
        _, (record_msg,) = plan_until_answered(camera, odom, 35.0,
                                               (records, planned_record_stamp))
        record = decode_reasoning(record_msg.data)
        assert record['node']['visual_prompt'] == prompt
        assert _alive(pid)
        rc = graph.stop(sig)
        assert rc == 0, '\n'.join(graph.lines[-20:])
        assert _wait_gone(pid)
        assert graph.lines[-1] == 'offemma-graph: stopped'
        assert any(f'{signal.Signals(sig).name}: stopping' in line for line in graph.lines)
    finally:
        graph.kill()


@pytest.mark.ros
@pytest.mark.slow
def test_no_autostart_is_started_once_the_unconfigured_planner_is_in_the_graph() -> None:
    """--no-autostart leaves planner_node for a lifecycle manager: it subscribes to nothing,
    so the ready check takes its presence in the graph, and says what to do next."""
    graph = GraphProcess(['--no-segment', '--set', 'planner_node:visual_prompt=raw',
                          '--backend', 'kinematic', '--no-autostart', '--namespace', 'manual'])
    try:
        graph.wait_ready()
        note = graph.wait_for_line('unconfigured (autostart false)', timeout=5)
        assert 'ros2 lifecycle set planner_node configure' in note
        assert not any('planner_node ready' in line for line in graph.lines)
        assert graph.stop(signal.SIGINT) == 0, '\n'.join(graph.lines[-20:])
    finally:
        graph.kill()


@pytest.mark.ros
@pytest.mark.slow
def test_planner_that_exits_on_bad_config_names_itself() -> None:
    graph = GraphProcess(['--no-segment', '--set', 'planner_node:backend=recorded',
                          '--set', 'planner_node:recorded.path=/no/such/replies.jsonl'])
    try:
        rc = graph.process.wait(timeout=60)
        assert rc == launcher.EXIT_CODES['planner_node'], '\n'.join(graph.lines[-20:])
        assert any('planner_node exited with status 1' in line for line in graph.lines)
        assert any('cannot start' in line for line in graph.lines)
    finally:
        graph.kill()


# -- the Jazzy launch file and the container (cannot run here: checked statically) -----

def test_launch_file_compiles_and_starts_both_nodes() -> None:
    import ast

    path = REPO / 'src' / 'offemma_planner' / 'launch' / 'offemma.launch.py'
    tree = ast.parse(path.read_text(), filename=str(path))
    compile(tree, str(path), 'exec')
    functions = {node.name for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}
    assert 'generate_launch_description' in functions
    strings = {node.value for node in ast.walk(tree)
               if isinstance(node, ast.Constant) and isinstance(node.value, str)}
    assert {'offemma_segment', 'segment_node', 'offemma_planner', 'planner_node'} <= strings
    assert {'namespace', 'params_file', 'use_sim_time'} <= strings


def test_dockerfile_refers_to_files_that_exist() -> None:
    dockerfile = (REPO / 'docker' / 'Dockerfile').read_text()
    assert dockerfile.splitlines()[[line.startswith('FROM') for line in
                                    dockerfile.splitlines()].index(True)] == 'FROM ros:jazzy'
    for needed in ('constraints.txt', 'config/fastdds_shm.xml', 'docker/entrypoint.sh',
                   'src/offemma_planner/launch/offemma.launch.py'):
        assert (REPO / needed).is_file(), needed
        assert Path(needed).name in dockerfile or needed.endswith('.launch.py')
    assert os.access(REPO / 'docker' / 'entrypoint.sh', os.X_OK)
    ignored = (REPO / 'docker' / 'Dockerfile.dockerignore').read_text().split()
    assert '.venv' in ignored


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_planner_node_alone_exits_0_on_signal(sig: int) -> None:
    """`ros2 run offemma_planner planner_node` as a user runs it: its own status is 0."""
    import subprocess
    import sys

    process = subprocess.Popen(
        [sys.executable, '-m', 'offemma_planner.node.planner_node', '--ros-args',
         '--params-file', str(PARAMS), '-p', 'visual_prompt:=raw', '-r', '__ns:=/alone'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert process.stdout is not None
        for line in process.stdout:
            if 'planner_node ready' in line:
                break
        else:
            pytest.fail(f'planner_node never got ready (rc {process.wait()})')
        process.send_signal(sig)
        assert process.wait(timeout=20) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
