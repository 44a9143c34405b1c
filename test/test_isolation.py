"""The suite's own DDS isolation: a domain per run that no parallel run of it holds."""

from __future__ import annotations

import contextlib
import fcntl
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def test_each_run_claims_a_ros_domain_that_no_other_run_holds() -> None:
    own = int(os.environ['ROS_DOMAIN_ID'])
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    free = 100 if own != 100 else 99
    held = []
    try:
        for domain in range(1, 101):
            if domain in (own, free):
                continue
            path = Path(tempfile.gettempdir()) / f'offemma-test-ros-domain-{domain}.lock'
            fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o666)
            held.append(fd)
            with contextlib.suppress(OSError):   # another run holds it: as good here
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
        env['ROS_DOMAIN_ID'] = '0'   # the user's domain: never used by the suite
        claimed = subprocess.run(
            [sys.executable, '-c', 'import os, conftest; print(os.environ["ROS_DOMAIN_ID"])'],
            cwd=HERE, env=env, capture_output=True, text=True, timeout=120, check=True)
        assert int(claimed.stdout.strip()) == free
    finally:
        for fd in held:
            os.close(fd)
