"""offemma-scenario: build obstacle scenario suites (the paper's Table 2) from bags.

    offemma-scenario build OUT_DIR --from BAG... [--types static,dynamic,sudden]
                     [--cases-per-type 20] [--seed S | --seeds S,S] [--format ros1|mcap]
                     [--person-from DIR] [--frames N] [--image-scale F] [--lateral-offset M]
                     [--shard I/N|auto|auto/N]
    offemma-scenario build OUT_DIR --manifest SUITE/manifest.yaml [--person-from DIR]
                     [--shard I/N|auto|auto/N]

Exit status: 0 done, 2 bad input (bag, manifest, options; one line on stderr), 130 Ctrl-C,
143 SIGTERM (OUT_DIR left as it was).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from offemma_msgs_py.config import load_yaml
from offemma_planner.core.errors import UsageError
from offemma_planner.evaluation.bags import TopicSelection
from offemma_planner.evaluation.shards import parse_shard, shard_value_joined
from offemma_planner.scenario.builder import BuildError, BuildRequest, build_suite, rebuild_suite
from offemma_planner.scenario.model import (
    FORMATS,
    SCENE_TYPES,
    Manifest,
    ManifestError,
    load_manifest,
    load_settings,
)

EXIT_OK, EXIT_USAGE = 0, 2
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143   # 128 + SIGINT, 128 + SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler's time limit, `kill`): the build ends as on Ctrl-C."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated


@contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises Terminated while the build runs, so that it cleans up as on Ctrl-C
    instead of dying with a half-written suite."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    earlier = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, earlier)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='offemma-scenario',
        description='Put obstacles (static, dynamic, sudden) into short spans of bags with '
                    'camera and odometry, one bag per case, and a manifest that rebuilds '
                    'them bit for bit. Score them with offemma-replay --suite.')
    sub = p.add_subparsers(dest='command', required=True)
    b = sub.add_parser('build', help='build a suite, or rebuild one from its manifest',
                       description='Build a suite into OUT_DIR (case bags + manifest.yaml).')
    b.add_argument('out', type=Path, metavar='OUT_DIR', help='folder for the suite')
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument('--from', dest='sources', nargs='+', type=Path, metavar='BAG',
                     help='source bags (each its own recording): camera, camera_info and '
                          'odometry topics')
    src.add_argument('--manifest', type=Path,
                     help="rebuild this suite's cases (same sources give the same bytes)")
    b.add_argument('--types', default=','.join(SCENE_TYPES),
                   help='scene types, comma-separated (default static,dynamic,sudden)')
    b.add_argument('--cases-per-type', type=int, default=20,
                   help='cases of each type (default 20: the paper has 60 in all)')
    b.add_argument('--seed', type=int, default=0, help='suite seed (default 0)')
    b.add_argument('--seeds', metavar='S,S,...',
                   help='several suite seeds: the cases of each in one suite (ids '
                        '<type>_s<seed>_<n>); the replay prints Table 2 per seed and pooled')
    b.add_argument('--format', dest='fmt', choices=FORMATS,
                   help='case bag format (default: that of the source bag)')
    b.add_argument('--person-from', type=Path, metavar='DIR',
                   help='a RELLIS-3D frame folder (.jpg and its .png label) to cut the '
                        'person sprite from; without it only rocks, poles and barriers')
    b.add_argument('--config', default='scenario.yaml',
                   help='scenario settings (default config/scenario.yaml)')
    b.add_argument('--vehicle-config', default='vehicle.yaml',
                   help='the vehicle spec (default config/vehicle.yaml)')
    b.add_argument('--replay-config', default='replay.yaml',
                   help='bag topics and camera mount (default config/replay.yaml)')
    b.add_argument('--frames', type=int, help='camera frames per case (config case.frames)')
    b.add_argument('--warmup', type=float, metavar='S',
                   help='camera frames of the S seconds before each case, replayed but never '
                        'deciding (config case.warmup_s; 0: none)')
    b.add_argument('--image-scale', type=float,
                   help='scale the images by F in (0, 1] (config output.image_scale)')
    b.add_argument('--lateral-offset', type=float, metavar='M',
                   help='static and sudden obstacles M metres left of the path (< 0: right)')
    b.add_argument('--force', action='store_true', help='replace a suite in OUT_DIR')
    b.add_argument('--shard', metavar='I/N',
                   help='write only the I-th (from 0) of N contiguous blocks of the cases, a '
                        'suite of its own; auto: I and N from SLURM_ARRAY_TASK_ID, _MIN, '
                        '_STEP and _COUNT, auto/N: I from JOB_COMPLETION_INDEX')
    return p


def _replay_defaults(name: str) -> tuple[TopicSelection, dict[str, float]]:
    try:
        data = load_yaml(name) or {}
    except (FileNotFoundError, ValueError) as exc:
        raise ManifestError(str(exc)) from exc
    found = data.get('topics') or {}
    selection = TopicSelection(camera=found.get('camera', TopicSelection.camera),
                               camera_info=found.get('camera_info', TopicSelection.camera_info),
                               odometry=found.get('odometry', TopicSelection.odometry))
    mount = {k: float(v) for k, v in (data.get('camera_mount') or {}).items()}
    return selection, mount


def _seeds(text: str | None) -> tuple[int, ...]:
    if text is None:
        return ()
    try:
        seeds = tuple(int(part) for part in text.split(',') if part.strip())
    except ValueError:
        raise BuildError(f'--seeds takes integers separated by commas, not {text!r}') from None
    if not seeds:
        raise BuildError('--seeds needs at least one seed')
    return seeds


def build(args: argparse.Namespace) -> Manifest:
    shard = parse_shard(args.shard, os.environ) if args.shard is not None else None
    selection, mount = _replay_defaults(args.replay_config)
    if args.manifest is not None:
        manifest = load_manifest(args.manifest)
        return rebuild_suite(manifest, args.out, args.person_from, force=args.force,
                             topic_selection=selection, shard=shard)
    settings = load_settings(args.config, args.vehicle_config)
    changes = {key: value for key, value in (
        ('frames', args.frames), ('warmup_s', args.warmup), ('image_scale', args.image_scale),
        ('lateral_offset_m', args.lateral_offset)) if value is not None}
    if changes:
        settings = replace(settings, **changes)
        settings.check('command line')
    request = BuildRequest(
        out=args.out, sources=tuple(args.sources),
        types=tuple(t.strip() for t in args.types.split(',') if t.strip()),
        cases_per_type=args.cases_per_type, seed=args.seed, seeds=_seeds(args.seeds),
        fmt=args.fmt,
        person_from=args.person_from, force=args.force, shard=shard)
    return build_suite(request, settings, mount, selection)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(shard_value_joined(sys.argv[1:] if argv is None
                                                        else argv))
    started = time.perf_counter()
    try:
        with _sigterm_interrupts():
            manifest = build(args)
    except (BuildError, ManifestError, UsageError, OSError) as exc:
        print(f'offemma-scenario: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        term = isinstance(exc, Terminated)
        print(f'offemma-scenario: {"terminated" if term else "interrupted"}; {args.out} is as '
              'it was before the build', file=sys.stderr)
        return EXIT_TERMINATED if term else EXIT_INTERRUPTED
    counts = {t: sum(c.scene_type == t for c in manifest.cases) for t in SCENE_TYPES}
    kinds = sorted({c.obstacle.kind for c in manifest.cases})
    print(f'offemma-scenario: {len(manifest.cases)} cases ('
          + ', '.join(f'{n} {t}' for t, n in counts.items() if n)
          + f'; {", ".join(kinds)}) in {manifest.root} '
          f'({time.perf_counter() - started:.1f} s); score them with: offemma-replay --suite '
          f'{manifest.root / "manifest.yaml"}')
    return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
