"""A params file an installed node cannot use is one line and exit status 2, not a traceback.

The README's `ros2 run ... --params-file config/offemma.params.yaml` only works from the
repository root; right after `colcon build && source install/setup.bash` rcl raised an
RCLError traceback. The nodes' shared runner (offemma_msgs_py.spin) now checks first.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from colcon_workspace import build_workspace, sourced_environment, without_repo_config

from offemma_msgs_py.spin import EXIT_USAGE, params_file_problem

NODES = (('offemma_planner', 'planner_node'), ('offemma_segment', 'segment_node'))


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory, repo_root):
    return build_workspace(tmp_path_factory.getbasetemp() / 'colcon_ws', repo_root)


@pytest.mark.parametrize(('package', 'node'), NODES)
def test_installed_node_given_a_params_path_that_is_not_there_says_so_in_one_line(
        colcon_install, package, node):
    workspace = colcon_install.parent   # as after `colcon build`: no config/ here
    env = sourced_environment(colcon_install, without_repo_config(os.environ))
    result = subprocess.run(
        [str(colcon_install / package / 'lib' / package / node), '--ros-args',
         '--params-file', 'config/offemma.params.yaml'],
        cwd=workspace, env=env, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == EXIT_USAGE, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    shipped = colcon_install / 'offemma_msgs_py' / 'share' / 'offemma_msgs_py' / 'config'
    assert lines[0].startswith(f'{node}: cannot start: --params-file config/offemma.params.yaml')
    assert f'relative to {workspace}' in lines[0]
    assert str(shipped / 'offemma.params.yaml') in lines[0]   # what to give instead


def test_a_params_file_that_is_not_yaml_is_named_with_its_line(tmp_path: Path):
    bad = tmp_path / 'bad.params.yaml'
    bad.write_text('planner_node:\n  ros__parameters:\n    samples: [1\n', encoding='utf-8')
    problem = params_file_problem(['node', '--ros-args', '--params-file', str(bad)])
    assert problem is not None
    assert problem.startswith(f'--params-file {bad}: not valid YAML')
    assert '(line 4)' in problem
    assert '\n' not in problem


def test_a_params_file_must_map_node_names(tmp_path: Path):
    listed = tmp_path / 'list.yaml'
    listed.write_text('- samples: 3\n', encoding='utf-8')
    assert 'maps node names' in str(params_file_problem(['--ros-args', '--params-file',
                                                          str(listed)]))


def test_readable_params_files_and_non_ros_arguments_pass(tmp_path: Path, repo_root: Path):
    shipped = repo_root / 'config' / 'offemma.params.yaml'
    # only --params-file inside --ros-args ... [--] is rcl's; a program's own is not checked
    assert params_file_problem(['node', '--params-file', 'missing.yaml', '--ros-args',
                                '--params-file', str(shipped), '--', '--params-file',
                                'missing.yaml']) is None
    assert params_file_problem(['node', '--ros-args', '--params-file', str(shipped),
                                '--params-file', str(tmp_path / 'missing.yaml')]) is not None
