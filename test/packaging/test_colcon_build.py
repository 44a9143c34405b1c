"""The three packages build with colcon as on a Jazzy install, and the result is usable."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package
from colcon_workspace import PACKAGES, build_workspace, without_repo_config

REPO_CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory, repo_root):
    # one build per session, shared with test/ros2cli
    return build_workspace(tmp_path_factory.getbasetemp() / 'colcon_ws', repo_root)


@pytest.mark.parametrize('package', PACKAGES)
def test_every_package_xml_is_a_valid_manifest(repo_root, package):
    """catkin_pkg (colcon, rosdep, bloom) must read it: a manifest it refuses makes colcon
    build the package as plain Python, without its ament hooks, and rosdep fail."""
    manifest = parse_package(repo_root / 'src' / package)   # raises InvalidPackage
    assert manifest.name == package
    assert manifest.get_build_type() == 'ament_python'


def test_every_package_is_on_the_ament_prefix_path(colcon_install):
    """colcon adds an ament_python package to AMENT_PREFIX_PATH (so `ros2 pkg prefix`, `ros2
    run` and launch find it) only when it read the package.xml."""
    for package in PACKAGES:
        hook = colcon_install / package / 'share' / package / 'hook' / 'ament_prefix_path.dsv'
        assert hook.is_file(), f'{package}: colcon did not build it as an ament package'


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
    env = without_repo_config(os.environ)
    env['PYTHONPATH'] = str(site)
    code = ('import offemma_msgs_py.config as c, offemma_msgs_py; '
            'print(offemma_msgs_py.__file__); print(c.config_dir())')
    out = subprocess.run([sys.executable, '-c', code], env=env, cwd=colcon_install,
                         capture_output=True, text=True, check=True, timeout=60).stdout.split()
    assert out[0].startswith(str(colcon_install)), out
    assert out[1] == str(colcon_install / 'offemma_msgs_py' / 'share' / 'offemma_msgs_py' /
                         'config')
