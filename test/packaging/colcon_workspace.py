"""A colcon workspace built from this checkout as a user builds it, once per test session.

Shared by test/packaging (what the install holds) and test/ros2cli (the real ros2 tools
over it), so the suite builds once. Not a test module: plain functions.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

COLCON = Path(sys.executable).with_name('colcon')
PACKAGES = ('offemma_msgs_py', 'offemma_segment', 'offemma_planner')
_BUILT = 'offemma-test-build-ok'


def build_workspace(workspace: Path, repo_root: Path) -> Path:
    """`colcon build` of the repository cloned into workspace/src/; returns the install/.

    Built once: a second call with the same folder returns the finished install. Raises
    AssertionError with colcon's output when the build fails.
    """
    install = workspace / 'install'
    if (workspace / _BUILT).is_file():
        return install
    if not COLCON.exists():
        raise AssertionError(f'colcon is part of the set-up (requirements.txt) but {COLCON} '
                             'is missing')
    checkout = workspace / 'src' / 'offemma'
    shutil.rmtree(workspace, ignore_errors=True)
    shutil.copytree(repo_root / 'src', checkout / 'src')
    shutil.copytree(repo_root / 'config', checkout / 'config')
    result = subprocess.run(
        [str(COLCON), 'build', '--base-paths', 'src', '--event-handlers', 'console_direct-'],
        cwd=workspace, env=without_repo_config(os.environ), capture_output=True, text=True,
        timeout=240, check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    (workspace / _BUILT).write_text('ok\n', encoding='utf-8')
    return install


def without_repo_config(env: Mapping[str, str]) -> dict[str, str]:
    """The environment without OFFEMMA_CONFIG_DIR, which the suite points at the checkout:
    an installed package must find its own installed config."""
    return {k: v for k, v in env.items() if k != 'OFFEMMA_CONFIG_DIR'}


def sourced_environment(install: Path, env: Mapping[str, str]) -> dict[str, str]:
    """`env` after `source install/setup.bash`, as a user's shell has it."""
    result = subprocess.run(
        ['bash', '-c', 'source "$1/setup.bash" && env -0', 'source', str(install)],
        env=dict(env), capture_output=True, timeout=60, check=True)
    pairs = (item.split('=', 1) for item in result.stdout.decode().split('\0') if '=' in item)
    return dict(pairs)
