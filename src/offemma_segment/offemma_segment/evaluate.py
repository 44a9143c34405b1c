"""Score the VP-Block against a RELLIS-3D label image: IoU per group and per surface.

The label (raw RELLIS ids) goes through config/rellis_to_groups.yaml: its `groups` give the
stage-1 ground truth, its `surfaces` the stage-2 classes inside the traversable group
(traversable ids without a surface count as other_traversable). Unmapped ids (void) are left
out of every score.

    python -m offemma_segment.evaluate IMAGE LABEL [--params FILE] [--overlay OUT.png]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from offemma_msgs_py.config import load_node_params
from offemma_msgs_py.legend import GROUPS, Legend

from .class_map import UNKNOWN, ClassMap, load_class_map
from .pipeline import GROUP_LABELS, SegmentationResult, VisualPromptPipeline
from .stage2 import SURFACES

IGNORE = 255


@dataclass(frozen=True)
class FrameScores:
    """IoU per stage-1 group and per stage-2 surface (None where neither side has the class)."""

    groups: dict[str, float | None]
    surfaces: dict[str, float | None]
    stage1_name: str
    timings_ms: dict[str, float]

    @staticmethod
    def mean(scores: dict[str, float | None]) -> float:
        present = [v for v in scores.values() if v is not None]
        return float(np.mean(present)) if present else float('nan')

    def table(self) -> str:
        """A Markdown table of both score sets."""
        lines = [f'Stage 1: {self.stage1_name}', '', '| class | IoU |', '|---|---|']
        for title, scores in (('group', self.groups), ('surface', self.surfaces)):
            for name, value in scores.items():
                shown = 'n/a (absent)' if value is None else f'{value:.3f}'
                lines.append(f'| {title} {name} | {shown} |')
            lines.append(f'| **{title} mean** | **{self.mean(scores):.3f}** |')
        return '\n'.join(lines)


def iou(pred: np.ndarray, truth: np.ndarray, value: int, valid: np.ndarray) -> float | None:
    """Intersection over union of one class on the valid pixels; None if absent from both."""
    p = (pred == value) & valid
    t = (truth == value) & valid
    union = int((p | t).sum())
    return None if union == 0 else int((p & t).sum()) / union


def truth_labels(label: np.ndarray, class_map: ClassMap, legend: Legend) -> np.ndarray:
    """RELLIS label ids -> legend ids of the VP-Block's output (IGNORE where unmapped)."""
    lut = np.full(256, IGNORE, dtype=np.uint8)
    for class_id in range(256):
        group = class_map.group_of[class_id]
        if group == UNKNOWN:
            continue
        name = class_map.surface_of.get(class_id, GROUP_LABELS[GROUPS[group]])
        lut[class_id] = legend.by_name(name).id
    return lut[label]


def score(result: SegmentationResult, label: np.ndarray, class_map: ClassMap,
          legend: Legend) -> FrameScores:
    if result.labels.shape != label.shape:
        raise ValueError(f'label {label.shape} and image {result.labels.shape[:2]} differ in '
                         'size')
    truth = truth_labels(label, class_map, legend)
    valid = truth != IGNORE
    group_of_label = np.full(256, UNKNOWN, dtype=np.uint8)
    for entry in legend.labels:
        if entry.group is not None:
            group_of_label[entry.id] = GROUPS.index(entry.group)
    pred_groups = group_of_label[result.labels]
    gt_groups = group_of_label[np.where(valid, truth, 0)]
    groups = {g: iou(pred_groups, gt_groups, i, valid) for i, g in enumerate(GROUPS)}
    surfaces = {s: iou(result.labels, truth, legend.by_name(s).id, valid) for s in SURFACES}
    return FrameScores(groups=groups, surfaces=surfaces, stage1_name=result.stage1_name,
                       timings_ms=result.timings_ms)


class OracleStage1:
    """Stage 1 replaced by the ground-truth groups: scores stage 2 on its own."""

    name = 'ground-truth groups (oracle stage 1)'

    def __init__(self, groups: np.ndarray) -> None:
        self.groups = groups

    def segment(self, rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        return cv2.resize(self.groups, size, interpolation=cv2.INTER_NEAREST)


def read_rgb(path: str | Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f'{path}: cannot read as an image')
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_label(path: str | Path) -> np.ndarray:
    label = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if label is None or label.ndim != 2 or label.dtype != np.uint8:
        raise ValueError(f'{path}: not a single-channel 8-bit label image')
    return label


def evaluate_frame(pipeline: VisualPromptPipeline, image_path: str | Path,
                   label_path: str | Path, class_map: ClassMap
                   ) -> tuple[FrameScores, SegmentationResult]:
    """Segment one image and score it against its RELLIS label."""
    result = pipeline.segment(read_rgb(image_path))
    return score(result, read_label(label_path), class_map, pipeline.legend), result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m offemma_segment.evaluate',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('image')
    parser.add_argument('label', help='single-channel PNG of raw RELLIS-3D ids')
    parser.add_argument('--params', default=None, help='params file (segment_node section)')
    parser.add_argument('--class-map', default='rellis_to_groups.yaml',
                        help='dataset ids -> groups and surfaces (default: %(default)s)')
    parser.add_argument('--oracle-stage1', action='store_true',
                        help='also score stage 2 with the label\'s groups as stage 1')
    parser.add_argument('--overlay', default=None, help='also write the overlay here (PNG)')
    parser.add_argument('--overlay-width', type=int, default=960,
                        help='width of the written overlay (default: %(default)s)')
    parser.add_argument('--overlay-colours', type=int, default=0,
                        help='quantise the written overlay to this many colours (2-256; a '
                             'smaller PNG for documentation); 0 = full colour')
    args = parser.parse_args(argv)
    try:
        pipeline = VisualPromptPipeline.from_params(load_node_params('segment_node',
                                                                     args.params))
        class_map = load_class_map(args.class_map)
        scores, result = evaluate_frame(pipeline, args.image, args.label, class_map)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(scores.table())
    if args.oracle_stage1:
        label = read_label(args.label)
        oracle = VisualPromptPipeline(pipeline.config,
                                      stage1=OracleStage1(class_map.groups(label)))
        oracle_scores = score(oracle.segment(read_rgb(args.image)), label, class_map,
                              oracle.legend)
        print()
        print(oracle_scores.table())
    if args.overlay:
        height = round(result.overlay.shape[0] * args.overlay_width / result.overlay.shape[1])
        small = cv2.resize(result.overlay, (args.overlay_width, height),
                           interpolation=cv2.INTER_AREA)
        if 2 <= args.overlay_colours <= 256:
            from PIL import Image  # noqa: PLC0415 - quantised overlay only

            Image.fromarray(small).quantize(args.overlay_colours).save(args.overlay,
                                                                       optimize=True)
        else:
            cv2.imwrite(args.overlay, cv2.cvtColor(small, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print(f'overlay written to {args.overlay}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
