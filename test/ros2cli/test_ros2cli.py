"""What a Jazzy user does with the real ros2 tools after colcon build and sourcing setup.bash.

`ros2 pkg`, `ros2 run` (the README's commands), `ros2 launch` with the replay's
--external-graph run against it, `ros2 topic echo`, `ros2 param`, a node dying under the
launch and Ctrl-C. See conftest.py for where `ros2` comes from.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml
from catkin_pkg.package import parse_package
from ros2_tools import Ros2, Ros2Process, colcon_workspace, process_environment

from offemma_msgs_py import topics
from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.node.params import planner_node_parameters
from offemma_planner.node.planner_node import READY_MESSAGE

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SHIPPED_PARAMS = ('$(ros2 pkg prefix offemma_msgs_py)/share/offemma_msgs_py/config/'
                  'offemma.params.yaml')
SEGMENT_READY = 'segmenting '
LAUNCH = ('launch', 'offemma_planner', 'offemma.launch.py')
PATH_TOPIC = f'/{topics.PLANNER_PATH}'             # the nodes run in the root namespace
REASONING_TOPIC = f'/{topics.PLANNER_REASONING}'


def node_pids(launch: Ros2Process) -> dict[str, int]:
    """{node: pid} from launch's 'process started with pid [N]' lines."""
    pids = {}
    for line in launch.lines:
        if 'process started with pid [' in line:
            name = line.split('[', 3)[2].split(']')[0].rsplit('-', 1)[0]
            pids[name] = int(line.rsplit('[', 1)[1].rstrip(']'))
    return pids


def ros2_until(ros2: Ros2, args: tuple[str, ...], done: Callable[[str], bool],
               tries: int = 10) -> subprocess.CompletedProcess[str]:
    """Run a ros2 command until its output satisfies `done`: the daemon that the first
    command starts, and a process that just started, take a moment to discover the graph."""
    result: object = None
    for _ in range(tries):
        try:
            result = ros2.run(*args, timeout=30.0)
        except subprocess.TimeoutExpired as lost:   # a service reply lost (see lifecycle_set)
            result = lost
            continue
        if done(result.stdout):
            return result
        time.sleep(0.5)
    raise AssertionError(f'ros2 {" ".join(args)}: {result}')


def echoed(text: str) -> dict:
    """The first message `ros2 topic echo` printed (YAML up to its '---')."""
    message = yaml.safe_load(text.split('\n---', 1)[0])
    assert isinstance(message, dict), text
    return message


def test_every_installed_package_xml_parses_with_catkin_pkg(ros2: Ros2):
    for package in colcon_workspace.PACKAGES:
        manifest = parse_package(ros2.install / package / 'share' / package)
        assert manifest.name == package


def test_ros2_pkg_knows_every_package_and_lists_the_nodes(ros2: Ros2):
    listed = ros2.run('pkg', 'list')
    assert listed.returncode == 0, listed.stderr
    for package in colcon_workspace.PACKAGES:
        assert package in listed.stdout.split(), f'ros2 pkg list lacks {package}'
    prefix = ros2.run('pkg', 'prefix', 'offemma_msgs_py')   # no package.xml parse, no prefix
    assert prefix.stdout.strip() == str(ros2.install / 'offemma_msgs_py'), prefix.stderr
    executables = ros2.run('pkg', 'executables').stdout.splitlines()
    assert 'offemma_planner planner_node' in executables
    assert 'offemma_segment segment_node' in executables


def readme_vehicle_section(repo_root: Path) -> str:
    text = (repo_root / 'README.md').read_text(encoding='utf-8')
    return text.split('## Run the nodes beside a vehicle', 1)[1].split('\n## ', 1)[0]


def readme_command(repo_root: Path, start: str) -> str:
    """The README's shell command that starts with `start`, continuation lines joined."""
    lines = readme_vehicle_section(repo_root).splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith(start))
    command = []
    for line in lines[first:]:
        command.append(line.rstrip('\\').strip())
        if not line.endswith('\\'):
            break
    return ' '.join(command).split('  #')[0]


def test_readme_replays_against_a_launch_on_sim_time(repo_root: Path):
    section = readme_vehicle_section(repo_root)
    assert '--external-graph' in section
    assert 'ros2 launch offemma_planner offemma.launch.py use_sim_time:=true' in section


def test_ros2_run_as_the_readme_shows_it(ros2: Ros2, tmp_path: Path, repo_root: Path):
    """A params path that is not there is one line; the README's command (run outside the
    repository) works, and segment_node logs the remapped camera topic it really reads."""
    missing = ros2.run('run', 'offemma_planner', 'planner_node', '--ros-args',
                       '--params-file', 'config/offemma.params.yaml', cwd=tmp_path)
    assert missing.returncode != 0
    assert 'Traceback' not in missing.stderr + missing.stdout
    assert missing.stderr.strip().splitlines() == [missing.stderr.strip()], missing.stderr
    assert 'planner_node: cannot start: --params-file config/offemma.params.yaml' in \
        missing.stderr
    planner = ros2.start_shell(readme_command(repo_root, 'ros2 run offemma_planner'),
                               cwd=tmp_path)
    segment = ros2.start_shell(f'ros2 run offemma_segment segment_node --ros-args '
                               f'--params-file {SHIPPED_PARAMS} '
                               f'-r {topics.CAMERA_IMAGE}:=/front/image_raw', cwd=tmp_path)
    try:
        planner.wait_for_line(READY_MESSAGE)
        line = segment.wait_for_line(SEGMENT_READY)
        assert f'{SEGMENT_READY}/front/image_raw ' in line
        for process in (planner, segment):
            process.interrupt()
            assert process.wait() == 0, process.output()
            assert process.left_behind() == []
    finally:
        planner.kill()
        segment.kill()


@pytest.fixture(scope='module')
def launched(ros2: Ros2) -> Iterator[Ros2Process]:
    """`ros2 launch` of both nodes, kinematic backend, following /clock."""
    launch = ros2.start(*LAUNCH, 'backend:=kinematic', 'use_sim_time:=true')
    try:
        launch.wait_for_line(SEGMENT_READY)
        launch.wait_for_line(READY_MESSAGE)
        yield launch
    finally:
        launch.kill()


def test_launch_starts_both_nodes_on_the_installed_transport_profile(ros2: Ros2, launched):
    listed = ros2_until(ros2, ('node', 'list'),
                        lambda out: {'/planner_node', '/segment_node'} <= set(out.split()))
    assert listed.returncode == 0, listed.stderr
    pids = node_pids(launched)
    assert set(pids) == {'segment_node', 'planner_node'}, launched.output()
    profile = ros2.install / 'offemma_msgs_py' / 'share' / 'offemma_msgs_py' / 'config' / \
        'fastdds_shm.xml'
    for name, pid in pids.items():
        env = process_environment(pid)
        assert env.get('FASTRTPS_DEFAULT_PROFILES_FILE') == str(profile), name
        assert env.get('ROS_DOMAIN_ID') == ros2.env['ROS_DOMAIN_ID'], name


def test_replay_against_the_launch_plans_every_frame_seen_by_topic_echo(
        ros2: Ros2, launched, tmp_path: Path):
    # with the type given, echo does not depend on the daemon having seen the topic yet
    # The sample bag's layout and full-size 1920x1200 frames (they cross the installed
    # shared-memory profile), four frames and uncompressed: decompressing the whole bz2
    # sample bag alone takes the replay about 15 s here.
    bag = make_bag(tmp_path / 'arc.bag', BagSpec(fmt='ros1', frames=4, compression='none')).path
    path_echo = ros2.start('topic', 'echo', '--once', PATH_TOPIC, 'nav_msgs/msg/Path')
    record_echo = ros2.start('topic', 'echo', '--once', '--full-length', REASONING_TOPIC,
                             'std_msgs/msg/String')
    try:
        ros2_until(ros2, ('topic', 'list', '-v'), lambda out: {PATH_TOPIC, REASONING_TOPIC}
                   <= subscribed_topics(out))   # both echoes, before the first plan
        replay = ros2.shell(
            f'ros2 run offemma_planner offemma-replay {bag} --external-graph '
            f'--max-frames 3 --out {tmp_path / "replay"} --no-progress --record-images off',
            timeout=300)
        assert replay.returncode == 0, replay.stdout + replay.stderr
        report = json.loads((tmp_path / 'replay' / 'report.json').read_text())
        assert (report['frames_total'], report['frames_ok']) == (3, 3), report
        assert report['backend'] == 'kinematic'
        assert path_echo.wait(timeout=60) == 0, path_echo.output()
        assert record_echo.wait(timeout=60) == 0, record_echo.output()
    finally:
        path_echo.kill()
        record_echo.kill()
    path = echoed(path_echo.output())
    assert path['header']['frame_id'] == 'odom'   # the launch's default: the odometry frame
    assert len(path['poses']) >= 2
    record = json.loads(echoed(record_echo.output())['data'])   # the full, valid JSON
    assert record['backend'] == 'kinematic'
    assert record['trajectory'], record


def subscribed_topics(listing: str) -> set[str]:
    """The topic names under 'Subscribed topics:' in `ros2 topic list -v`."""
    section = listing.split('Subscribed topics:', 1)[-1] if 'Subscribed topics:' in listing \
        else ''
    return {line.split()[1] for line in section.splitlines() if line.strip().startswith('* ')}


def test_ros2_param_describe_and_an_out_of_range_set_is_refused(ros2: Ros2, launched):
    spec = next(s for s in planner_node_parameters() if s.name == 'samples')
    assert spec.range is not None
    low, high = spec.range
    described = ros2_until(ros2, ('param', 'describe', '/planner_node', 'samples'),
                           lambda out: 'Min value' in out)
    assert spec.description in described.stdout
    assert f'Min value: {low}' in described.stdout and f'Max value: {high}' in described.stdout
    refused = ros2.run('param', 'set', '/planner_node', 'samples', str(high + 1))
    assert 'Setting parameter failed' in refused.stdout + refused.stderr, refused
    kept = ros2.run('param', 'get', '/planner_node', 'samples').stdout
    assert kept.startswith('Integer value is: ') and int(kept.split(':')[1]) <= high, kept


def test_ctrl_c_ends_the_launch_with_0_and_leaves_no_process(launched):
    pids = node_pids(launched)
    launched.interrupt()
    assert launched.wait() == 0, launched.output()
    assert launched.left_behind() == [], launched.output()
    assert 'Caught exception' not in launched.output()
    for name in pids:
        assert 'process has finished cleanly' in '\n'.join(
            line for line in launched.lines if f'[{name}-' in line), name


def test_a_node_survives_signals_repeated_while_it_exits(ros2: Ros2):
    """Ctrl-C under ros2 launch reaches a node twice (terminal, then launch): the second
    SIGINT, landing while the interpreter exits, must not kill it (status -2)."""
    node = ros2.start('run', 'offemma_planner', 'planner_node', '--ros-args',
                      '-p', 'backend:=kinematic')
    try:
        line = node.wait_for_line(READY_MESSAGE)
        assert line
        pid = next(p for p in node.left_behind() if p != node.process.pid
                   and 'planner_node' in Path(f'/proc/{p}/cmdline').read_text())
        deadline = time.monotonic() + 30
        while node.process.poll() is None and time.monotonic() < deadline:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGINT)   # the node itself, again and again
            time.sleep(0.01)
        assert node.wait() == 0, node.output()
        assert 'process has died' not in node.output() and 'failure -2' not in node.output()
    finally:
        node.kill()


def test_a_node_that_dies_ends_the_launch_non_zero_and_says_which(ros2: Ros2):
    launch = ros2.start(*LAUNCH, 'backend:=kinematic')
    try:
        launch.wait_for_line(SEGMENT_READY)
        launch.wait_for_line(READY_MESSAGE)
        os.kill(node_pids(launch)['planner_node'], signal.SIGKILL)
        code = launch.wait(timeout=60)
        assert code != 0, launch.output()
        launch.wait_for_line('planner_node was killed by signal 9: stopping the graph', 5)
        launch.wait_for_line('process has finished cleanly', 5)   # segment_node, stopped
        assert launch.left_behind() == [], launch.output()
    finally:
        launch.kill()


def test_a_parameter_no_node_can_take_ends_the_launch_before_any_node_starts(ros2: Ros2):
    launch = ros2.start(*LAUNCH, 'backend:=telepathy')
    try:
        assert launch.wait(timeout=60) != 0, launch.output()
        launch.wait_for_line("backend = 'telepathy' is not one of", 5)
        assert node_pids(launch) == {}, launch.output()
    finally:
        launch.kill()


def test_start_segment_false_warns_when_the_planner_reads_segmentation(ros2: Ros2):
    warned = ros2.start(*LAUNCH, 'start_segment:=false', 'backend:=kinematic')
    raw = ros2.start(*LAUNCH, 'start_segment:=false', 'visual_prompt:=raw',
                     'backend:=kinematic')
    try:
        for launch in (warned, raw):
            launch.wait_for_line(READY_MESSAGE)
        assert 'start_segment:=false but planner_node reads the segmentation overlay' in \
            warned.output()
        assert '(visual_prompt raw)' in raw.wait_for_line(READY_MESSAGE)
        assert 'start_segment:=false' not in raw.output()
        for launch in (warned, raw):
            assert set(node_pids(launch)) == {'planner_node'}
            launch.interrupt()
            assert launch.wait() == 0, launch.output()
    finally:
        warned.kill()
        raw.kill()


def lifecycle_state(ros2: Ros2, node: str, expected: str) -> str:
    """`ros2 lifecycle get NODE` until it names `expected` (a just-started node takes a
    moment to be discovered)."""
    return ros2_until(ros2, ('lifecycle', 'get', node),
                      lambda out: out.startswith(expected), tries=20).stdout


def image_subscriptions(ros2: Ros2, node: str) -> set[str]:
    """The topics `node` subscribes to with an image type, as `ros2 node info` lists them."""
    info = ros2.run('node', 'info', node).stdout
    subscribers = info.split('Subscribers:', 1)[-1].split('Publishers:', 1)[0]
    return {line.split(':', 1)[0].strip() for line in subscribers.splitlines()
            if 'sensor_msgs/msg/Image' in line}


def subscription_becomes(ros2: Ros2, node: str, topic: str, expected: bool) -> bool:
    """Whether `ros2 node info` comes to show `node` subscribed to `topic` (or not, as
    `expected` says) within 10 s: a change of its subscriptions reaches the daemon's view of
    the graph a moment later."""
    for _ in range(20):
        if (topic in image_subscriptions(ros2, node)) == expected:
            return True
        time.sleep(0.5)
    return False


def lifecycle_set(ros2: Ros2, launch: Ros2Process, node: str, transition: str,
                  state: str) -> None:
    """`ros2 lifecycle set NODE TRANSITION`, then `get` until it names `state`.

    The CLI waits for its reply without a deadline, and Fast DDS can drop the reply to a new
    client on a loaded machine (offemma_msgs_py.service_calls says why): the transition is
    made, the CLI never hears it. Such a CLI is ended by the timeout, and the node's state
    alone then says whether the transition was made."""
    try:
        done = ros2.run('lifecycle', 'set', node, transition, timeout=60)
    except subprocess.TimeoutExpired:
        pass
    else:
        assert 'Transitioning successful' in done.stdout, (done, launch.output())
    assert lifecycle_state(ros2, node, state.split(maxsplit=1)[0]).startswith(state)


def test_ros2_lifecycle_brings_unconfigured_nodes_up_and_down(ros2: Ros2):
    """autostart:=false leaves both nodes unconfigured for a lifecycle manager; the real
    `ros2 lifecycle` configures and activates each (its image input subscribed only while
    active: segment_node the camera, planner_node the overlay), deactivates it (the
    subscription gone: no frame segmented or planned) and cleans it up."""
    launch = ros2.start(*LAUNCH, 'backend:=kinematic', 'autostart:=false')
    inputs = {'/segment_node': topics.CAMERA_IMAGE,
              '/planner_node': '/' + topics.SEGMENTATION_OVERLAY}
    try:
        nodes = ros2_until(ros2, ('lifecycle', 'nodes'),
                           lambda out: set(inputs) <= set(out.split()), tries=20)
        assert nodes.returncode == 0, nodes
        for node, topic in inputs.items():
            assert lifecycle_state(ros2, node, 'unconfigured').startswith('unconfigured [1]')
            assert subscription_becomes(ros2, node, topic, False)
        for node, topic in inputs.items():
            lifecycle_set(ros2, launch, node, 'configure', 'inactive [2]')
            assert subscription_becomes(ros2, node, topic, False)
            lifecycle_set(ros2, launch, node, 'activate', 'active [3]')
            assert subscription_becomes(ros2, node, topic, True)
        for node, topic in inputs.items():
            lifecycle_set(ros2, launch, node, 'deactivate', 'inactive [2]')
            assert subscription_becomes(ros2, node, topic, False)
            lifecycle_set(ros2, launch, node, 'cleanup', 'unconfigured [1]')
        launch.interrupt()
        assert launch.wait() == 0, launch.output()
        assert launch.left_behind() == []
    finally:
        launch.kill()
