"""offemma-train-segformer: fine-tune a SegFormer as the four-group stage 1.

Reads data in the RELLIS-3D layout: camera images and single-channel label PNGs of raw
RELLIS ids, listed in split files of "image_path label_path" lines (relative to --data-root,
as RELLIS-3D's train.lst / val.lst are). Labels are pooled into sky / traversable /
non_traversable / obstacle with config/rellis_to_groups.yaml; unmapped ids (void) are ignored
by the loss. Starts from a local checkpoint directory (--init) or a fresh SegformerConfig
(--arch b0 or tiny), writes a save_pretrained checkpoint (model + image processor) that stage 1
loads with `stage1.backend: segformer`, `stage1.weights: OUT`, `stage1.class_map: groups`,
and reports per-class IoU on the validation list.

    offemma-train-segformer --train-list train.lst --val-list val.lst --data-root ROOT \\
        --out checkpoints/seg --arch b0 --epochs 20 --size 512 512
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from offemma_msgs_py.legend import GROUPS

from .class_map import UNKNOWN, ClassMap, load_class_map
from .evaluate import read_label, read_rgb
from .stage1 import IMAGENET_MEAN, IMAGENET_STD

ARCHS = ('b0', 'tiny')


@dataclass(frozen=True)
class Sample:
    image: Path
    label: Path


def read_split(list_file: str | Path, data_root: str | Path | None = None) -> list[Sample]:
    """Parse a split file: one "image_path label_path" pair per line, '#' comments allowed.

    Relative paths are taken from data_root (default: the list file's folder). Errors name the
    file and the line.
    """
    list_path = Path(list_file)
    root = Path(data_root) if data_root is not None else list_path.parent
    samples = []
    for number, raw in enumerate(list_path.read_text(encoding='utf-8').splitlines(), 1):
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise ValueError(f'{list_path}:{number}: expected "image_path label_path", '
                             f'got {line!r}')
        image, label = (Path(p) if Path(p).is_absolute() else root / p for p in parts)
        for path in (image, label):
            if not path.is_file():
                raise ValueError(f'{list_path}:{number}: no such file {path}')
        samples.append(Sample(image, label))
    if not samples:
        raise ValueError(f'{list_path}: no samples')
    return samples


def load_pair(sample: Sample, size: tuple[int, int], class_map: ClassMap
              ) -> tuple[np.ndarray, np.ndarray]:
    """RGB image and group-index target (UNKNOWN = ignored), both resized to (width, height)."""
    rgb = cv2.resize(read_rgb(sample.image), size, interpolation=cv2.INTER_AREA)
    target = cv2.resize(class_map.groups(read_label(sample.label)), size,
                        interpolation=cv2.INTER_NEAREST)
    return rgb, target


def make_config(arch: str) -> Any:
    """A fresh SegformerConfig for the four groups: b0 (the paper-sized defaults) or tiny."""
    from transformers import SegformerConfig  # noqa: PLC0415 - optional (torch)

    labels: dict[str, Any] = {'num_labels': len(GROUPS), 'id2label': dict(enumerate(GROUPS)),
              'label2id': {g: i for i, g in enumerate(GROUPS)},
              'semantic_loss_ignore_index': UNKNOWN}
    if arch == 'b0':
        return SegformerConfig(**labels)
    if arch == 'tiny':
        return SegformerConfig(depths=[1, 1, 1, 1], hidden_sizes=[8, 16, 24, 32],
                               num_attention_heads=[1, 1, 1, 1], decoder_hidden_size=32,
                               **labels)
    raise ValueError(f'--arch {arch!r} is not one of {", ".join(ARCHS)}')


def confusion(pred: np.ndarray, target: np.ndarray, classes: int) -> np.ndarray:
    valid = target != UNKNOWN
    index = target[valid].astype(np.int64) * classes + pred[valid].astype(np.int64)
    return np.bincount(index, minlength=classes * classes).reshape(classes, classes)


def iou_per_class(matrix: np.ndarray) -> dict[str, float | None]:
    hits = np.diag(matrix).astype(np.float64)
    union = matrix.sum(axis=0) + matrix.sum(axis=1) - hits
    return {g: (None if union[i] == 0 else float(hits[i] / union[i]))
            for i, g in enumerate(GROUPS)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='offemma-train-segformer',
                                     description='Fine-tune a SegFormer as the four-group '
                                                 'stage 1 on RELLIS-3D-style data.')
    parser.add_argument('--train-list', required=True, help='"image label" lines')
    parser.add_argument('--val-list', required=True, help='"image label" lines')
    parser.add_argument('--data-root', default=None,
                        help='folder the list paths are relative to (default: the list\'s)')
    parser.add_argument('--out', required=True, type=Path, help='checkpoint directory to write')
    start = parser.add_mutually_exclusive_group()
    start.add_argument('--init', default=None, help='local checkpoint directory to start from')
    start.add_argument('--arch', default='b0', choices=ARCHS,
                       help='fresh SegformerConfig (default: %(default)s)')
    parser.add_argument('--class-map', default='rellis_to_groups.yaml',
                        help='dataset ids -> groups (default: %(default)s)')
    parser.add_argument('--size', nargs=2, type=int, default=(512, 512),
                        metavar=('HEIGHT', 'WIDTH'), help='training input size')
    parser.add_argument('--epochs', type=int, default=10)
    parser.add_argument('--batch-size', type=int, default=4)
    parser.add_argument('--lr', type=float, default=6e-5)
    parser.add_argument('--weight-decay', type=float, default=0.01)
    parser.add_argument('--device', default='cpu', help='cpu, cuda, cuda:N')
    parser.add_argument('--no-flip', dest='flip', action='store_false',
                        help='no random left-right mirroring of training images')
    parser.add_argument('--seed', type=int, default=0)
    return parser


def _positive(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for name in ('epochs', 'batch_size'):
        if getattr(args, name) < 1:
            parser.error(f'--{name.replace("_", "-")} must be at least 1')
    if min(args.size) < 32:
        parser.error('--size must be at least 32 32')
    if args.lr <= 0:
        parser.error('--lr must be positive')


def train(args: argparse.Namespace) -> dict[str, Any]:
    """The training run; returns the report it also writes to OUT/training_report.json."""
    # data errors first: they should not wait for torch and transformers to import
    class_map = load_class_map(args.class_map)
    height, width = args.size
    size = (width, height)
    # the lists are checked whole now; the pixels are read batch by batch (a RELLIS-3D split
    # does not fit in memory at training size)
    train_set = read_split(args.train_list, args.data_root)
    val_set = read_split(args.val_list, args.data_root)
    load_pair(train_set[0], size, class_map)  # fail early on an unreadable first pair

    import torch  # noqa: PLC0415 - optional (torch)
    from transformers import SegformerForSemanticSegmentation, SegformerImageProcessor  # noqa: PLC0415 - optional

    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    device = torch.device(args.device)
    if device.type == 'cuda' and not torch.cuda.is_available():
        raise ValueError(f'--device {args.device}: CUDA is not available')

    processor = SegformerImageProcessor(size={'height': height, 'width': width},
                                        image_mean=list(IMAGENET_MEAN),
                                        image_std=list(IMAGENET_STD), do_reduce_labels=False)
    if args.init:
        if not Path(args.init).is_dir():
            raise ValueError(f'--init {args.init}: no such checkpoint directory')
        model = SegformerForSemanticSegmentation.from_pretrained(
            args.init, num_labels=len(GROUPS), id2label=dict(enumerate(GROUPS)),
            label2id={g: i for i, g in enumerate(GROUPS)}, ignore_mismatched_sizes=True,
            semantic_loss_ignore_index=UNKNOWN)
        source = f'checkpoint {args.init}'
    else:
        model = SegformerForSemanticSegmentation(make_config(args.arch))
        source = f'fresh SegformerConfig ({args.arch})'
    model.to(device)  # type: ignore[arg-type]
    model.train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=args.lr,
                                  weight_decay=args.weight_decay)

    def batch(items: list[tuple[np.ndarray, np.ndarray]]) -> tuple[Any, Any]:
        pixels = processor(images=[rgb for rgb, _ in items], return_tensors='pt')
        targets = torch.from_numpy(np.stack([t for _, t in items]).astype(np.int64))
        return pixels['pixel_values'].to(device), targets.to(device)

    losses: list[float] = []
    print(f'training from {source} on {len(train_set)} images, validating on {len(val_set)}, '
          f'{height}x{width}, {args.epochs} epochs, device {device}')
    for epoch in range(args.epochs):
        started = time.perf_counter()
        order = rng.permutation(len(train_set))
        epoch_losses = []
        for first in range(0, len(order), args.batch_size):
            items = [load_pair(train_set[i], size, class_map)
                     for i in order[first:first + args.batch_size]]
            if args.flip:  # left-right mirror: the groups do not care about sides
                items = [(rgb[:, ::-1].copy(), target[:, ::-1].copy())
                         if rng.random() < 0.5 else (rgb, target) for rgb, target in items]
            pixels, targets = batch(items)
            loss = model(pixel_values=pixels, labels=targets).loss
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            epoch_losses.append(float(loss.detach()))
        losses.append(float(np.mean(epoch_losses)))
        print(f'epoch {epoch + 1}/{args.epochs}: loss {losses[-1]:.4f} '
              f'({time.perf_counter() - started:.1f} s)')

    model.eval()
    matrix = np.zeros((len(GROUPS), len(GROUPS)), dtype=np.int64)
    with torch.inference_mode():
        for first in range(0, len(val_set), args.batch_size):
            items = [load_pair(sample, size, class_map)
                     for sample in val_set[first:first + args.batch_size]]
            pixels, _ = batch(items)
            logits = torch.nn.functional.interpolate(model(pixel_values=pixels).logits,
                                                     size=(height, width), mode='bilinear',
                                                     align_corners=False)
            preds = logits.argmax(dim=1).cpu().numpy()
            for pred, (_, target) in zip(preds, items, strict=True):
                matrix += confusion(pred, target, len(GROUPS))
    ious = iou_per_class(matrix)
    present = [v for v in ious.values() if v is not None]
    mean_iou = float(np.mean(present)) if present else float('nan')
    print('validation IoU: ' + ', '.join(
        f'{g} {"n/a" if v is None else f"{v:.3f}"}' for g, v in ious.items())
        + f'; mean {mean_iou:.3f}')

    args.out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(args.out)
    processor.save_pretrained(args.out)
    report = {'source': source, 'epochs': args.epochs, 'size': [height, width],
              'train_images': len(train_set), 'val_images': len(val_set),
              'epoch_losses': losses, 'val_iou': ious, 'val_mean_iou': mean_iou,
              'class_map': str(args.class_map)}
    (args.out / 'training_report.json').write_text(json.dumps(report, indent=2) + '\n',
                                                   encoding='utf-8')
    print(f'checkpoint written to {args.out}; use it with stage1.backend: segformer, '
          f'stage1.weights: {args.out}, stage1.class_map: groups')
    return report


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _positive(parser, args)
    try:
        train(args)
    except (OSError, ValueError) as exc:
        print(f'offemma-train-segformer: error: {exc}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
