"""The output directory's checks before a replay starts: writable, and not holding another
run (a replay goes on in one only with --resume and the same bags and settings)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagIndex
from offemma_planner.replay.settings import RUN_FILE, ReplaySettings, RunSpec, UsageError


def check_out(settings: ReplaySettings, out: Path, run: RunSpec, index: BagIndex
              ) -> dict[str, Any]:
    """Refuse to mix runs: an out dir with frames needs --resume and the same bags and run."""
    run_fields: dict[str, Any] = {k: v for k, v in vars(run).items() if k != 'name'}
    run_fields['sets'] = list(run.sets)
    identity: dict[str, Any] = {'bags': [str(p.resolve()) for p in settings.bags],
                                'run': run_fields,
                                'stride': settings.stride, 'topics': vars(settings.topics).copy(),
                                'frames_in_bags': len(index.frames),
                                'max_frames': settings.max_frames,
                                'scoring': scoring_identity(settings)}
    if settings.shard is not None:
        identity['shard'] = settings.shard.to_json()
    check_writable(out)
    frames_file = out / rep.FRAMES_FILE
    if frames_file.exists() and not settings.resume:
        raise UsageError(f'{out} already holds a replay ({rep.FRAMES_FILE}); use --resume to '
                         'continue it or another --out')
    if settings.resume and (out / RUN_FILE).exists():
        try:
            previous = json.loads((out / RUN_FILE).read_text(encoding='utf-8'))
        except (OSError, ValueError) as exc:
            raise UsageError(f'{out / RUN_FILE}: not a run file this replay can check --resume '
                             f'against ({exc}); remove it to resume anyway') from None
        if not isinstance(previous, dict) or not isinstance(previous.get('identity'), dict) \
                or _resumable(previous['identity']) != _resumable(identity):
            raise UsageError(f'{out}: --resume with other bags or settings than the run it '
                             f'holds ({out / RUN_FILE})')
    return identity


def _resumable(identity: dict[str, Any]) -> dict[str, Any]:
    """What a --resume must share with the run it continues: all but --max-frames, which
    may grow the run or report a first part of it (shards that merge must share it too)."""
    return {key: value for key, value in identity.items() if key != 'max_frames'}


def scoring_identity(settings: ReplaySettings) -> dict[str, Any]:
    """How frames are scored (horizons, failure threshold): part of a run's identity, so that
    --resume and --merge never mix frames scored two ways."""
    return {'horizons': [float(h) for h in settings.scoring.horizons],
            'failure_l2_m': float(settings.scoring.failure_l2_m)}


def check_writable(out: Path, option: str = '--out') -> None:
    """OUT must be a directory this process can write in (or one it can create): refused
    in one line before anything starts, not a traceback after the graph did. The test is a
    directory made and removed where OUT is to go, because os.access says yes to root
    wherever it asks (/sys, /proc) and mkdir there fails later."""
    if out.exists() and not out.is_dir():
        raise UsageError(f'{option} {out}: exists and is not a directory')
    existing = next((p for p in (out, *out.parents) if p.exists()), None)
    if existing is None or not existing.is_dir():
        raise UsageError(f'{option} {out}: {existing} is not a directory')
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f'{option} {out}: {existing} is not writable')
    try:
        os.rmdir(tempfile.mkdtemp(prefix='.offemma-write-check-', dir=existing))
    except OSError as exc:
        raise UsageError(f'{option} {out}: cannot write in {existing} '
                         f'({exc.strerror or exc})') from None
