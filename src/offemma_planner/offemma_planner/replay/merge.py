"""`offemma-replay --merge OUT SHARD_DIR...`: one report from the shards of a split replay.

Each shard's frames.jsonl already holds its frames' scores (every frame was scored against
the bag's own odometry when it was planned), so merging is a union of records: the report's
numbers are computed from all of them exactly as one run over all the frames computes its
own. Shards must come from one command line (same bags, settings and shard count), each
block once and complete; anything else is refused before OUT is written.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.plots import plot_birdseye, plot_l2_over_time
from offemma_planner.evaluation.scoring import ScoringConfig, aggregate
from offemma_planner.replay.out_dir import check_writable
from offemma_planner.replay.session import row_of
from offemma_planner.replay.settings import RUN_FILE, ReplaySettings, UsageError


@dataclass(frozen=True)
class ShardOutput:
    """One shard's output directory, read."""

    path: Path
    identity: dict[str, Any]
    report: dict[str, Any]
    records: list[dict[str, Any]]

    @property
    def shard(self) -> tuple[int, int]:
        shard = self.identity.get('shard') or {}
        return int(shard.get('index', 0)), int(shard.get('count', 1))


def read_shard(path: Path) -> ShardOutput:
    """A shard's run.json, report.json and frames.jsonl; UsageError when one is missing."""
    files = {name: path / name for name in (RUN_FILE, rep.REPORT_JSON, rep.FRAMES_FILE)}
    missing = [name for name, file in files.items() if not file.is_file()]
    if missing:
        raise UsageError(f'{path} is not a finished replay: no {", ".join(missing)}')
    try:
        run = json.loads(files[RUN_FILE].read_text(encoding='utf-8'))
        report = json.loads(files[rep.REPORT_JSON].read_text(encoding='utf-8'))
    except ValueError as exc:
        raise UsageError(f'{path}: unreadable {RUN_FILE} or {rep.REPORT_JSON}: {exc}') from None
    return ShardOutput(path, dict(run.get('identity') or {}), report,
                       rep.read_frames(files[rep.FRAMES_FILE]))


def check_shards(shards: Sequence[ShardOutput]) -> None:
    """One command line's shards, each block once, each complete; else a UsageError."""
    if not shards:
        raise UsageError('--merge needs at least one shard directory')

    def common(identity: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in identity.items() if k != 'shard'}

    first = shards[0]
    count = first.shard[1]
    for shard in shards[1:]:
        mine, theirs = common(shard.identity), common(first.identity)
        if mine != theirs:
            differ = sorted(key for key in set(mine) | set(theirs)
                            if mine.get(key) != theirs.get(key))
            raise UsageError(f'{shard.path} and {first.path} are replays of other bags or '
                             f'settings ({", ".join(differ)} differ): only shards of one run '
                             'merge')
        if shard.shard[1] != count:
            raise UsageError(f'{shard.path} is shard {shard.shard[0]}/{shard.shard[1]}, '
                             f'{first.path} one of {count}')
    indices = sorted(shard.shard[0] for shard in shards)
    if indices != list(range(count)):
        absent = sorted(set(range(count)) - set(indices))
        repeated = sorted({i for i in indices if indices.count(i) > 1})
        problems = [*([f'missing {", ".join(map(str, absent))}'] if absent else []),
                    *([f'twice {", ".join(map(str, repeated))}'] if repeated else [])]
        raise UsageError(f'--merge needs shards 0..{count - 1} once each: '
                         f'{"; ".join(problems)}')
    seen: dict[int, Path] = {}
    for shard in shards:
        selected = shard.report.get('frames_selected')
        if selected is not None and len(shard.records) != int(selected):
            raise UsageError(f'{shard.path} holds {len(shard.records)} of its {selected} frames '
                             '(interrupted? finish it with --resume first)')
        for record in shard.records:
            if record['index'] in seen:
                raise UsageError(f'frame {record["index"]} is in both {seen[record["index"]]} '
                                 f'and {shard.path}')
            seen[record['index']] = shard.path


def shard_scoring(shard: ShardOutput, settings: ReplaySettings) -> ScoringConfig:
    """The scoring the shards ran with (their run.json); a merge never rescores them another
    way. Shards written before run.json recorded it take the command line's."""
    recorded = shard.identity.get('scoring')
    if not isinstance(recorded, dict):
        return settings.scoring
    try:
        return ScoringConfig(horizons=tuple(float(h) for h in recorded['horizons']),
                             failure_l2_m=float(recorded['failure_l2_m']))
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f'{shard.path / RUN_FILE}: unreadable scoring ({exc})') from None


def merge(out: Path, shard_dirs: Sequence[Path], settings: ReplaySettings) -> dict[str, Any]:
    """Write OUT's report.json, report.md, frames.jsonl, frames.csv and plots from the
    shards; returns the report, scored as the shards were (horizons, failure threshold)."""
    check_writable(out, '--merge OUT')
    shards = sorted((read_shard(Path(d)) for d in shard_dirs), key=lambda s: s.shard[0])
    check_shards(shards)
    settings = replace(settings, scoring=shard_scoring(shards[0], settings))
    if out.resolve() in {shard.path.resolve() for shard in shards}:
        raise UsageError(f'--merge: OUT {out} is one of the shards')
    if (out / rep.FRAMES_FILE).exists():
        raise UsageError(f'{out} already holds a replay ({rep.FRAMES_FILE}); choose another OUT')
    records = sorted((r for shard in shards for r in shard.records), key=lambda r: r['index'])
    summary = aggregate(records, settings.scoring)
    first = shards[0].report
    configuration = dict(first.get('configuration') or {})
    planner = dict(configuration.get('planner') or {})
    row = row_of(out.name, records, summary, planner)
    report = {
        **summary,
        'frames_selected': sum(int(s.report.get('frames_selected') or 0) for s in shards),
        'backend': row.backend, 'model': row.model, 'method': row.method,
        'visual_prompt': row.visual_prompt,
        'l2_definition': first.get('l2_definition'),
        'configuration': configuration,
        'scoring': {'horizons': list(settings.scoring.horizons),
                    'failure_l2_m': settings.scoring.failure_l2_m},
        'bags': first.get('bags'),
        'versions': rep.versions(),
        'shards': [{'path': str(s.path), 'shard': s.shard[0], 'frames': len(s.records),
                    'replay_s': s.report.get('replay_s'),
                    'throughput_fps': s.report.get('throughput_fps')} for s in shards],
    }
    out.mkdir(parents=True, exist_ok=True)
    with rep.FrameLog(out / rep.FRAMES_FILE) as log:
        for record in records:
            log.append(record)
    rep.write_json(out / rep.REPORT_JSON, report)
    rep.write_atomic(out / rep.REPORT_MD, rep.render_markdown(
        [row], settings.scoring.horizons, f'offemma-replay: {out.name}',
        notes=[f'Merged from {len(shards)} shards: '
               + ', '.join(str(s.path) for s in shards)]))
    rep.write_atomic(out / rep.FRAMES_CSV, rep.frames_csv(records, settings.scoring.horizons))
    plot_birdseye(records, out / 'birdseye.png', settings.birdseye_frames)
    plot_l2_over_time(records, out / 'l2_over_time.png', settings.scoring.horizons)
    for shard in shards:
        for image in shard.path.glob('camera_*.png'):
            shutil.copy2(image, out / image.name)
    return report
