"""The three packages build with colcon as on a Jazzy install, and the result is usable."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

COLCON = Path(sys.executable).with_name('colcon')
REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'
PACKAGES = ('offemma_msgs_py', 'offemma_segment', 'offemma_planner')


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory, repo_root):
    if not COLCON.exists():
        pytest.fail(f'colcon is part of the set-up (requirements.txt) but {COLCON} is missing')
    workspace = tmp_path_factory.mktemp('colcon_ws')
    # as a user would: the repository cloned into the workspace's src/
    checkout = workspace / 'src' / 'offemma'
    shutil.copytree(repo_root / 'src', checkout / 'src')
    shutil.copytree(repo_root / 'config', checkout / 'config')
    env = {k: v for k, v in os.environ.items() if k != 'OFFEMMA_CONFIG_DIR'}
    result = subprocess.run(
        [str(COLCON), 'build', '--base-paths', 'src', '--event-handlers', 'console_direct-'],
        cwd=workspace, env=env, capture_output=True, text=True, timeout=240, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / 'install'


def test_every_package_is_registered_with_ament(colcon_install):
    for package in PACKAGES:
        marker = (colcon_install / package / 'share' / 'ament_index' / 'resource_index'
                  / 'packages' / package)
        assert marker.is_file(), f'{package} lacks its ament index marker'
        assert (colcon_install / package / 'share' / package / 'package.xml').is_file()


def test_ros2_run_finds_the_nodes(colcon_install):
    """`ros2 run PKG EXE` looks in install/PKG/lib/PKG."""
    for package, executable in (('offemma_segment', 'segment_node'),
                                ('offemma_planner', 'planner_node')):
        assert (colcon_install / package / 'lib' / package / executable).is_file(), executable


def test_launch_file_and_config_are_installed(colcon_install):
    share = colcon_install / 'offemma_planner' / 'share' / 'offemma_planner' / 'launch'
    assert any(share.glob('*.launch.py')), 'launch file not installed'
    config = colcon_install / 'offemma_msgs_py' / 'share' / 'offemma_msgs_py' / 'config'
    shipped = sorted(p.relative_to(REPO_CONFIG).as_posix() for p in REPO_CONFIG.rglob('*')
                     if p.is_file())
    installed = sorted(p.relative_to(config).as_posix() for p in config.rglob('*')
                       if p.is_file())
    assert installed == shipped


def test_installed_package_finds_its_installed_config(colcon_install):
    site = next((colcon_install / 'offemma_msgs_py' / 'lib').glob('python3*/site-packages'))
    env = {k: v for k, v in os.environ.items() if k != 'OFFEMMA_CONFIG_DIR'}
    env['PYTHONPATH'] = str(site)
    code = ('import offemma_msgs_py.config as c, offemma_msgs_py; '
            'print(offemma_msgs_py.__file__); print(c.config_dir())')
    out = subprocess.run([sys.executable, '-c', code], env=env, cwd=colcon_install,
                         capture_output=True, text=True, check=True, timeout=60).stdout.split()
    assert out[0].startswith(str(colcon_install)), out
    assert out[1] == str(colcon_install / 'offemma_msgs_py' / 'share' / 'offemma_msgs_py' /
                         'config')
