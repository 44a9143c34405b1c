"""offemma-scenario: build obstacle scenario suites (the paper's Table 2) from bags.

    offemma-scenario build OUT_DIR --from BAG... [--types static,dynamic,sudden]
                     [--cases-per-type 20] [--seed S | --seeds S,S] [--format ros1|mcap]
                     [--person-from DIR] [--frames N] [--image-scale F] [--lateral-offset M]
    offemma-scenario build OUT_DIR --manifest SUITE/manifest.yaml [--person-from DIR]

Exit status: 0 done, 2 bad input (bag, manifest, options; one line on stderr).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

from offemma_msgs_py.config import load_yaml
from offemma_planner.evaluation.bags import TopicSelection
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
    b.add_argument('--image-scale', type=float,
                   help='scale the images by F in (0, 1] (config output.image_scale)')
    b.add_argument('--lateral-offset', type=float, metavar='M',
                   help='static and sudden obstacles M metres left of the path (< 0: right)')
    b.add_argument('--force', action='store_true', help='replace a suite in OUT_DIR')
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
    selection, mount = _replay_defaults(args.replay_config)
    if args.manifest is not None:
        manifest = load_manifest(args.manifest)
        return rebuild_suite(manifest, args.out, args.person_from, force=args.force,
                             topic_selection=selection)
    settings = load_settings(args.config, args.vehicle_config)
    changes = {key: value for key, value in (
        ('frames', args.frames), ('image_scale', args.image_scale),
        ('lateral_offset_m', args.lateral_offset)) if value is not None}
    if changes:
        settings = replace(settings, **changes)
        settings.check('command line')
    request = BuildRequest(
        out=args.out, sources=tuple(args.sources),
        types=tuple(t.strip() for t in args.types.split(',') if t.strip()),
        cases_per_type=args.cases_per_type, seed=args.seed, seeds=_seeds(args.seeds),
        fmt=args.fmt,
        person_from=args.person_from, force=args.force)
    return build_suite(request, settings, mount, selection)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    started = time.perf_counter()
    try:
        manifest = build(args)
    except (BuildError, ManifestError, OSError) as exc:
        print(f'offemma-scenario: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130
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
