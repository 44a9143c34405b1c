"""Where a suite is written: OUT checked, the suite built in a hidden folder and moved in
at the end, so that an interrupted build leaves OUT as it was (ROS-free)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from offemma_planner.scenario.model import MANIFEST_FILE

#: what a suite folder holds that --force may replace: case bags and the manifest
SUITE_ENTRY = re.compile(r'^(static|dynamic|sudden)(_s\d+)?_\d{3}(\.bag)?$')


class BuildError(ValueError):
    """A suite that cannot be built (bag, placement, sprite, output folder); one line."""


def check_out(out: Path, force: bool) -> None:
    """OUT must be a folder that is empty or absent, unless --force."""
    if out.exists() and not out.is_dir():
        raise BuildError(f'{out} exists and is not a folder')
    if out.is_dir() and any(out.iterdir()) and not force:
        what = f'a suite ({MANIFEST_FILE})' if (out / MANIFEST_FILE).exists() else 'files'
        raise BuildError(f'{out} already holds {what}; use --force to replace it or another '
                         'folder')


def _suite_entries(folder: Path) -> list[Path]:
    """An earlier suite's case bags and manifest in `folder` (what --force replaces)."""
    return [entry for entry in folder.iterdir()
            if entry.name == MANIFEST_FILE or SUITE_ENTRY.match(entry.name)]


@contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held off for the few renames that put a written suite in place:
    one that comes then is dropped, the suite being complete a moment later."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = (signal.SIGINT, signal.SIGTERM)
    earlier = {signum: signal.signal(signum, signal.SIG_IGN) for signum in caught}
    try:
        yield
    finally:
        for signum, handler in earlier.items():
            signal.signal(signum, handler)


def _move_in(staging: Path, out: Path, existed: bool) -> None:
    """The suite written in `staging` becomes OUT: OUT itself when it did not exist, else
    its entries replace the earlier suite's (the manifest leaves first and comes last, so a
    manifest never names a bag that is not there)."""
    if not existed:
        staging.rename(out)
        return
    replaced = staging / '.replaced'
    replaced.mkdir()
    for entry in sorted(_suite_entries(out), key=lambda e: e.name != MANIFEST_FILE):
        entry.rename(replaced / entry.name)
    for entry in sorted(staging.iterdir(), key=lambda e: e.name == MANIFEST_FILE):
        if entry != replaced:
            entry.rename(out / entry.name)
    shutil.rmtree(staging)


@contextmanager
def staged(out: Path) -> Iterator[Path]:
    """A hidden folder (in OUT, or beside it while OUT does not exist) to write a suite in,
    moved into OUT when the block ends. Anything that stops the block (an error, Ctrl-C,
    SIGTERM) removes that folder and the parents it made: OUT is left as it was."""
    out = Path(os.path.abspath(out))
    existed = out.is_dir()
    home = out if existed else out.parent
    made = [p for p in (home, *home.parents) if not p.exists()]
    home.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f'.{out.name}.build-', dir=home))
    try:
        yield staging
        with _signals_held():
            _move_in(staging, out, existed)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in made:   # innermost first
            try:
                folder.rmdir()
            except OSError:
                break
        raise
