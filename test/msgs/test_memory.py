"""keep_large_buffers: a second frame-sized buffer reuses the first one's pages."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

# Allocates and frees a 6.9 MB buffer, then counts the page faults a second one takes.
PROBE = '''
import resource, sys
from offemma_msgs_py.memory import keep_large_buffers
kept = keep_large_buffers() if sys.argv[1] == "keep" else None
frame = 1920 * 1200 * 3
first = bytearray(frame)
del first
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
second = bytearray(frame)
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
'''

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != 'glibc',
                                reason='mallopt thresholds are glibc behaviour')


def _faults(mode: str) -> tuple[str, int]:
    out = subprocess.run([sys.executable, '-c', PROBE, mode], capture_output=True, text=True,
                         check=True).stdout.split()
    return out[0], int(out[1])


def test_a_second_frame_buffer_takes_no_fresh_pages_once_kept():
    kept, faults = _faults('keep')
    assert kept == 'True'
    assert faults < 100        # the freed buffer's pages are reused


def test_without_it_every_frame_buffer_faults_its_pages_in():
    _, faults = _faults('default')
    assert faults > 1000       # 6.9 MB is about 1,700 pages: the cost keep_large_buffers saves
