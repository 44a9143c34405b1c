"""offemma-segment: run the VP-Block on image files, without ROS.

    offemma-segment IMAGE... --out DIR [--params FILE]

writes DIR/<stem>_mask.png (legend colours), <stem>_overlay.png (camera + mask + names) and
<stem>_labels.png (single-channel legend ids) for every input. An image that cannot be read
gets an error line naming it; the others are still processed and the exit code is 1.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from offemma_msgs_py.config import load_node_params

from .pipeline import VisualPromptPipeline
from .stage1 import Stage1Error


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='offemma-segment',
                                     description='Segment images with the OFF-EMMA VP-Block.')
    parser.add_argument('images', nargs='+', metavar='IMAGE', help='image files (jpg, png, ...)')
    parser.add_argument('--out', required=True, type=Path, help='output directory')
    parser.add_argument('--params', default=None,
                        help='params file whose segment_node section configures the pipeline '
                             '(default: config/offemma.params.yaml)')
    parser.add_argument('--quiet', action='store_true', help='no per-image timing lines')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        pipeline = VisualPromptPipeline.from_params(load_node_params('segment_node',
                                                                     args.params))
    except (OSError, ValueError, KeyError, Stage1Error) as exc:
        print(f'offemma-segment: error: {exc}', file=sys.stderr)
        return 2
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f'offemma-segment: error: cannot create --out {args.out}: {exc}', file=sys.stderr)
        return 2
    if not args.quiet:
        print(f'stage 1: {pipeline.stage1_name}')
    failures = 0
    for name in args.images:
        path = Path(name)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
        if bgr is None or bgr.size == 0:
            reason = ('not a readable image' if path.is_file() else
                      'is a directory' if path.is_dir() else 'no such file')
            print(f'offemma-segment: error: {path}: {reason}', file=sys.stderr)
            failures += 1
            continue
        result = pipeline.segment(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        outputs = {
            'mask': cv2.cvtColor(result.mask, cv2.COLOR_RGB2BGR),
            'overlay': cv2.cvtColor(result.overlay, cv2.COLOR_RGB2BGR),
            'labels': result.labels,
        }
        for kind, pixels in outputs.items():
            target = args.out / f'{path.stem}_{kind}.png'
            if not cv2.imwrite(str(target), pixels):
                print(f'offemma-segment: error: cannot write {target}', file=sys.stderr)
                failures += 1
        if not args.quiet:
            print(f'{path}: {result.timings_ms["total"]:.1f} ms -> {args.out}/{path.stem}_*.png')
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
