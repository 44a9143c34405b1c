"""The ros2cli tier: the real ros2 tools over a colcon-built workspace (ros2_tools.py).

Every command runs in the suite's own DDS domain with LOCALHOST discovery
(test/conftest.py) and the workspace's environment; the ros2 daemon the commands start is
stopped at the end of the session.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from ros2_tools import Ros2, colcon_workspace, ros2_bin


@pytest.fixture(scope='session')
def ros2(tmp_path_factory: pytest.TempPathFactory, repo_root: Path) -> Iterator[Ros2]:
    tools = ros2_bin(tmp_path_factory)
    install = colcon_workspace.build_workspace(
        tmp_path_factory.getbasetemp() / 'colcon_ws', repo_root)
    env = colcon_workspace.without_repo_config(os.environ)
    # a replay run in this process earlier set its own Fast DDS profile in os.environ (from
    # the checkout's config): the installed tools pick theirs
    for variable in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        env.pop(variable, None)
    if tools is not None:
        env['PATH'] = f'{tools / "bin"}{os.pathsep}{env.get("PATH", "")}'
        env['PYTHONPATH'] = os.pathsep.join(p for p in (str(tools), env.get('PYTHONPATH'))
                                            if p)
    env = colcon_workspace.sourced_environment(install, env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['ROS_DOMAIN_ID'] == os.environ['ROS_DOMAIN_ID']   # the suite's own domain
    env.update({'PYTHONUNBUFFERED': '1', 'RCUTILS_COLORIZED_OUTPUT': '0',
                'ROS_LOG_DIR': str(tmp_path_factory.mktemp('ros_log'))})
    tool = Ros2(env, install)
    try:
        yield tool
    finally:
        tool.stop_daemon()
