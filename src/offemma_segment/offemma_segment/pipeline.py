"""The VP-Block as a plain module: camera RGB -> label ids, colour mask and overlay.

No ROS here: the CLI, the segment_node and the replay tool all call
`VisualPromptPipeline.segment()`. Stage 1 gives the four groups at a reduced working
resolution, stage 2 splits the traversable group into surfaces, and the labels are coloured
with config/legend.yaml and upsampled to the camera's size.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import cv2
import numpy as np

from offemma_msgs_py.legend import GROUPS, Legend, load_legend

from .class_map import UNKNOWN, load_class_map
from .stage1 import (
    TRAVERSABLE,
    BuiltinHeuristic,
    SegformerStage1,
    Stage1,
    Stage1Error,
    TorchScriptStage1,
    work_images,
)
from .stage2 import OTHER, SURFACES, rgb_to_lab, split_surfaces

BACKENDS = ('builtin', 'segformer', 'torchscript')

GROUP_LABELS = {'sky': 'sky', 'traversable': OTHER, 'non_traversable': 'non_traversable',
                'obstacle': 'obstacle'}
"""Stage-1 group -> the legend label it is painted with (traversable before stage 2)."""


@dataclass(frozen=True)
class PipelineConfig:
    """Everything the pipeline needs; the segment_node's parameters, flattened, say the same."""

    legend_file: str = 'legend.yaml'
    stage1_backend: str = 'builtin'
    stage1_weights: str = ''
    stage1_class_map: str = 'rellis_to_groups.yaml'
    stage1_device: str = 'cpu'
    stage1_input_width: int = 1024
    stage1_input_height: int = 640
    work_width: int = 320
    stage2_enabled: bool = True
    stage2_clusters: int = 4
    stage2_sample_pixels: int = 4000
    stage2_seed: int = 0
    overlay_alpha: float = 0.5
    overlay_names: bool = True
    overlay_min_region: float = 0.02

    # params-file name -> field name
    PARAMS: ClassVar[dict[str, str]] = {
        'legend_file': 'legend_file',
        'stage1.backend': 'stage1_backend',
        'stage1.weights': 'stage1_weights',
        'stage1.class_map': 'stage1_class_map',
        'stage1.device': 'stage1_device',
        'stage1.input_width': 'stage1_input_width',
        'stage1.input_height': 'stage1_input_height',
        'work_width': 'work_width',
        'stage2.enabled': 'stage2_enabled',
        'stage2.clusters': 'stage2_clusters',
        'stage2.sample_pixels': 'stage2_sample_pixels',
        'stage2.seed': 'stage2_seed',
        'overlay.alpha': 'overlay_alpha',
        'overlay.names': 'overlay_names',
        'overlay.min_region': 'overlay_min_region',
    }

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> PipelineConfig:
        """From flattened segment_node params; unknown keys (topics etc.) are ignored."""
        defaults = cls()
        values: dict[str, Any] = {}
        for key, attr in cls.PARAMS.items():
            if key in params:
                kind = type(getattr(defaults, attr))
                value = params[key]
                if kind is bool and not isinstance(value, bool):
                    raise ValueError(f'parameter {key} must be true or false, got {value!r}')
                try:
                    values[attr] = kind(value)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f'parameter {key}: {value!r} is not a {kind.__name__}'
                                     ) from exc
        return cls(**values).checked()

    def checked(self) -> PipelineConfig:
        if self.stage1_backend not in BACKENDS:
            raise ValueError(f'stage1.backend {self.stage1_backend!r} is not one of '
                             f'{", ".join(BACKENDS)}')
        if not 16 <= self.work_width <= 4096:
            raise ValueError(f'work_width {self.work_width} must be 16-4096')
        if not 1 <= self.stage2_clusters <= 16:
            raise ValueError(f'stage2.clusters {self.stage2_clusters} must be 1-16')
        if self.stage2_sample_pixels < 100:
            raise ValueError(f'stage2.sample_pixels {self.stage2_sample_pixels} must be >= 100')
        if not 0.0 <= self.overlay_alpha <= 1.0:
            raise ValueError(f'overlay.alpha {self.overlay_alpha} must be 0-1')
        return self


@dataclass
class SegmentationResult:
    """One frame's VP-Block output, all at the input image's size."""

    labels: np.ndarray  # HxW uint8 legend ids (mono8)
    mask: np.ndarray  # HxWx3 uint8 legend colours (rgb8)
    overlay: np.ndarray  # HxWx3 uint8 camera blended with the mask, names drawn (rgb8)
    timings_ms: dict[str, float]
    stage1_name: str
    clusters: tuple[tuple[Any, str], ...] = field(default=())
    groups: np.ndarray | None = None  # working-resolution group indices (UNKNOWN = 255)


def make_stage1(config: PipelineConfig) -> Stage1:
    """The configured stage-1 backend; Stage1Error with a clear message when it cannot start."""
    if config.stage1_backend == 'builtin':
        return BuiltinHeuristic()
    try:
        class_map = load_class_map(config.stage1_class_map)
    except (OSError, ValueError) as exc:
        raise Stage1Error(f'stage1.class_map: {exc}') from exc
    if config.stage1_backend == 'segformer':
        return SegformerStage1(config.stage1_weights, class_map, config.stage1_device)
    return TorchScriptStage1(config.stage1_weights, class_map, config.stage1_device,
                             input_size=(config.stage1_input_width, config.stage1_input_height))


class VisualPromptPipeline:
    """Stage 1 + stage 2 + rendering, built once and called per frame."""

    def __init__(self, config: PipelineConfig | None = None,
                 stage1: Stage1 | None = None) -> None:
        self.config = (config or PipelineConfig()).checked()
        self.legend: Legend = load_legend(self.config.legend_file)
        self.stage1: Stage1 = stage1 if stage1 is not None else make_stage1(self.config)
        self._unknown_id = self.legend.by_name('unknown').id
        self._group_lut = np.full(256, self._unknown_id, dtype=np.uint8)
        for index, group in enumerate(GROUPS):
            self._group_lut[index] = self.legend.by_name(GROUP_LABELS[group]).id
        self._surface_ids = np.array([self.legend.by_name(s).id for s in SURFACES],
                                     dtype=np.uint8)
        self._display_names = {label.id: label.name.replace('_', ' ')
                               for label in self.legend.labels}
        # legend id -> stage-1 group index, for oracle labels (UNKNOWN: no group, keep)
        self._id_to_group = np.full(256, UNKNOWN, dtype=np.uint8)
        for label in self.legend.labels:
            if label.group is not None:
                self._id_to_group[label.id] = GROUPS.index(label.group)

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> VisualPromptPipeline:
        """From the flattened segment_node params (offemma_msgs_py.config.load_node_params)."""
        return cls(PipelineConfig.from_params(params))

    def warm_up(self, width: int = 640, height: int = 400) -> float:
        """Segment one synthetic frame (sky above, ground below), so that the first camera
        frame does not pay for first-call set-up: OpenCV builds its Lab tables on the first
        conversion (about 0.1 s on 2 cores), a network stage 1 its kernels. Returns the
        seconds it took."""
        start = time.perf_counter()
        depth = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]
        sky, ground = np.array([150, 190, 235], np.float32), np.array([90, 110, 60], np.float32)
        column = (sky * (1.0 - depth) + ground * depth).astype(np.uint8)
        self.segment(np.ascontiguousarray(np.broadcast_to(column, (height, width, 3))))
        return time.perf_counter() - start

    @property
    def stage1_name(self) -> str:
        return self.stage1.name

    def segment(self, rgb: np.ndarray,
                oracle_labels: np.ndarray | None = None) -> SegmentationResult:
        """Segment one HxWx3 uint8 RGB image. oracle_labels (HxW legend ids, such as a
        scenario bag's ground-truth obstacles) replace stage 1's groups wherever their id
        has a group; elsewhere (id 0, unknown) stage 1's own classes stay."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or rgb.size == 0:
            raise ValueError(f'expected a non-empty HxWx3 uint8 RGB image, got {rgb.dtype} '
                             f'{rgb.shape}')
        rgb = np.ascontiguousarray(rgb)  # views such as bgr[:, :, ::-1] are fine too
        timings: dict[str, float] = {}
        cfg = self.config
        height, width = rgb.shape[:2]
        work_w = min(cfg.work_width, width)
        work_size = (work_w, max(1, round(height * work_w / width)))

        start = time.perf_counter()
        small, mid = work_images(rgb, work_size)
        lab = rgb_to_lab(small)  # for the built-in stage 1 and for stage 2
        if isinstance(self.stage1, BuiltinHeuristic):
            groups: np.ndarray = self.stage1.classify(small, mid, lab)
        else:
            groups = np.asarray(self.stage1.segment(rgb, work_size), dtype=np.uint8)
        if groups.shape != (work_size[1], work_size[0]):
            groups = cv2.resize(groups, work_size, interpolation=cv2.INTER_NEAREST)
        if oracle_labels is not None:
            groups = self._with_oracle(groups, oracle_labels, work_size)
        timings['stage1'] = _ms_since(start)

        start = time.perf_counter()
        labels_small = cv2.LUT(groups, self._group_lut)   # a copy; stage 2 writes into it
        clusters: tuple[tuple[Any, str], ...] = ()
        if cfg.stage2_enabled:
            split = split_surfaces(small, groups == TRAVERSABLE, cfg.stage2_clusters,
                                   cfg.stage2_sample_pixels, cfg.stage2_seed, lab_image=lab)
            inside = split.names >= 0
            labels_small[inside] = self._surface_ids[split.names[inside]]
            clusters = split.clusters
        timings['stage2'] = _ms_since(start)

        start = time.perf_counter()
        labels = upscale_nearest(labels_small, (width, height))
        mask = upscale_nearest(self.legend.colorize(labels_small), (width, height))
        overlay = cv2.addWeighted(rgb, 1.0 - cfg.overlay_alpha, mask, cfg.overlay_alpha, 0.0)
        if cfg.overlay_names:
            self._draw_names(overlay, labels_small, width / work_size[0])
        timings['render'] = _ms_since(start)
        timings['total'] = sum(timings.values())
        return SegmentationResult(labels=labels, mask=mask, overlay=overlay, timings_ms=timings,
                                  stage1_name=self.stage1.name, clusters=clusters,
                                  groups=groups)

    def _with_oracle(self, groups: np.ndarray, oracle: np.ndarray,
                     work_size: tuple[int, int]) -> np.ndarray:
        oracle = np.asarray(oracle)
        if oracle.ndim != 2 or oracle.dtype != np.uint8 or oracle.size == 0:
            raise ValueError(f'oracle labels must be HxW uint8 legend ids, got {oracle.dtype} '
                             f'{oracle.shape}')
        small = self._id_to_group[cv2.resize(oracle, work_size,
                                             interpolation=cv2.INTER_NEAREST)]
        return np.where(small != UNKNOWN, small, groups).astype(np.uint8)

    def _draw_names(self, overlay: np.ndarray, labels_small: np.ndarray, scale: float) -> None:
        """Set-of-Mark style: the label name at the centre of every large region."""
        min_pixels = self.config.overlay_min_region * labels_small.size
        font_scale = max(0.4, overlay.shape[1] / 1600.0)
        thickness = max(1, round(font_scale * 2))
        # a label with fewer pixels in all than a named region needs cannot have one
        large_labels = np.flatnonzero(np.bincount(labels_small.ravel(), minlength=256)
                                      >= max(min_pixels, 1))
        for label_id in large_labels:
            if label_id == self._unknown_id:
                continue
            # BBDT: the same components and stats as the default (Spaghetti) in about half
            # the time here, 0.37 against 0.72 ms a label at 320x200
            _, components, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(
                (labels_small == label_id).astype(np.uint8), 8, cv2.CV_32S, cv2.CCL_BBDT)
            name = self._display_names[int(label_id)]
            large = np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= min_pixels) + 1
            for component in large:
                cy, cx = _most_interior_point(components, stats[component], int(component))
                _put_label(overlay, name, (int((cx + 0.5) * scale), int((cy + 0.5) * scale)),
                           font_scale, thickness)


def upscale_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`image` at `size` (width, height) by nearest neighbour, as cv2.INTER_NEAREST gives it.
    Where the height is a whole multiple, OpenCV scales only the width and the rows are
    repeated: the same pixels at about half the CPU for a 1920x1200 mask or label image."""
    width, height = size
    rows = image.shape[0]
    if height % rows:
        return cv2.resize(image, size, interpolation=cv2.INTER_NEAREST)
    wide = cv2.resize(image, (width, rows), interpolation=cv2.INTER_NEAREST)
    return np.repeat(wide, height // rows, axis=0)


def _most_interior_point(components: np.ndarray, stats: np.ndarray,
                         component: int) -> tuple[int, int]:
    """(row, column) of the component's pixel farthest from its border: a region's centroid
    may lie outside it. Only its bounding box is searched, padded by one background pixel,
    which gives the same distances as the whole image at a fraction of the cost."""
    left, top = int(stats[cv2.CC_STAT_LEFT]), int(stats[cv2.CC_STAT_TOP])
    box = components[top:top + int(stats[cv2.CC_STAT_HEIGHT]),
                     left:left + int(stats[cv2.CC_STAT_WIDTH])]
    inside = np.pad((box == component).astype(np.uint8), 1)
    depth = cv2.distanceTransform(inside, cv2.DIST_L2, 3)[1:-1, 1:-1]
    row, column = np.unravel_index(int(depth.argmax()), depth.shape)
    return top + int(row), left + int(column)


def _put_label(image: np.ndarray, text: str, centre: tuple[int, int], font_scale: float,
               thickness: int) -> None:
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(text, font, font_scale, thickness)
    x = int(np.clip(centre[0] - tw // 2, 0, max(0, image.shape[1] - tw)))
    y = int(np.clip(centre[1] + th // 2, th, max(th, image.shape[0] - base)))
    pad = max(2, thickness * 2)
    cv2.rectangle(image, (x - pad, y - th - pad), (x + tw + pad, y + base + pad), (0, 0, 0),
                  cv2.FILLED)
    cv2.putText(image, text, (x, y), font, font_scale, (255, 255, 255), thickness, cv2.LINE_AA)


def _ms_since(start: float) -> float:
    return (time.perf_counter() - start) * 1000.0


__all__ = ['BACKENDS', 'GROUP_LABELS', 'UNKNOWN', 'PipelineConfig', 'SegmentationResult',
           'Stage1Error', 'VisualPromptPipeline', 'make_stage1', 'upscale_nearest']
