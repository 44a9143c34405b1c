"""Stage 1: the four broad groups (sky, traversable, non_traversable, obstacle).

Three backends behind one method, `segment(rgb, size) -> group-index image`:
- BuiltinHeuristic: colour, texture and image geometry; needs no weights, and says so;
- SegformerStage1: a transformers semantic-segmentation checkpoint directory;
- TorchScriptStage1: a TorchScript module returning per-class logits.
Both networks map their class ids to groups through a ClassMap (config/rellis_to_groups.yaml
or the identity for a four-group model such as offemma-train-segformer writes).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from offemma_msgs_py.legend import GROUPS

from .class_map import ClassMap
from .stage2 import rgb_to_lab

SKY, TRAVERSABLE, NON_TRAVERSABLE, OBSTACLE = (GROUPS.index(g) for g in GROUPS)

BUILTIN_NAME = 'builtin heuristic (no trained weights)'


class Stage1(Protocol):
    name: str

    def segment(self, rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Group indices (uint8, UNKNOWN where none) of `rgb`, as an image of (width, height)."""


class Stage1Error(RuntimeError):
    """A stage-1 backend that cannot start (missing weights, bad class map, bad device)."""


def _majority(labels: np.ndarray, classes: int, ksize: int) -> np.ndarray:
    """Each pixel takes the most frequent label of its ksize x ksize neighbourhood (the
    lowest label among equally frequent ones).

    Votes are counted as integers (an unnormalised box filter; ksize * ksize must fit a
    byte) and compared class by class, which avoids a float image per class and an argmax
    over the stacked votes."""
    winner = np.zeros(labels.shape, dtype=np.uint8)
    most: np.ndarray | None = None
    more = np.empty(labels.shape, dtype=bool)
    for c in range(classes):
        votes = cv2.boxFilter((labels == c).astype(np.uint8), -1, (ksize, ksize),
                              normalize=False)
        if most is None:
            most = votes
            continue
        np.greater(votes, most, out=more)
        winner[more] = c
        np.maximum(most, votes, out=most)
    return winner


@dataclass
class BuiltinHeuristic:
    """A weight-free stand-in for a trained stage-1 network; fast and honest, not accurate.

    At the size it is asked for (the pipeline's working resolution) it computes CIE Lab
    colour and a local texture measure (mean gradient magnitude), then:
    - sky: bright, low-chroma or blue, smooth pixels connected to the top edge;
    - horizon: the lowest row the sky reaches (robustly), or 40 % of the height without sky;
    - obstacle: strongly saturated colours that vegetation and soil do not have (red, magenta,
      saturated blue, vivid yellow), anywhere below the sky;
    - traversable, below the horizon: green grass colours, brown soil colours, bright nearly
      colourless reflections (puddles); in the near field (the lower part of the ground)
      also smooth ground and the sharp light/dark contrast of water in ruts;
    - everything else (trees, bushes, dark textured regions, structure above the horizon):
      non_traversable.
    A majority filter then removes speckle.
    """

    name: str = BUILTIN_NAME

    def segment(self, rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Classifies at `size` itself: the pipeline's working resolution."""
        return self.classify(*work_images(rgb, size))

    def classify(self, small: np.ndarray, mid: np.ndarray,
                 lab: np.ndarray | None = None) -> np.ndarray:
        """Groups of `small` (the working resolution); texture is measured on `mid`, the
        same view at twice the size (`work_images`). `lab` is `rgb_to_lab(small)` when the
        caller has it (the pipeline shares it with stage 2)."""
        h, w = small.shape[:2]
        gray = cv2.cvtColor(mid, cv2.COLOR_RGB2GRAY).astype(np.float32)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
        texture = cv2.resize(cv2.magnitude(gx, gy), (w, h), interpolation=cv2.INTER_AREA)
        texture = cv2.blur(texture, (5, 5))
        lab = rgb_to_lab(small) if lab is None else lab
        light, a, b = lab[..., 0], lab[..., 1], lab[..., 2]
        chroma = np.hypot(a, b)
        hue = hue_degrees(a, b)

        sky_like = (((light > 72) & (chroma < 25)) | ((light > 50) & (b < -15))) & (texture < 45)
        sky = _connected_to_top(sky_like)
        horizon = _horizon_row(sky, h)
        rows = np.arange(h, dtype=np.float32)[:, None] * np.ones((1, w), dtype=np.float32)
        below = rows > horizon

        artificial = (chroma > 40) & ((hue < 40) | (hue > 290) | ((hue > 220) & (b < -30))
                                      | ((hue > 75) & (hue < 100) & (chroma > 60)))
        green = (chroma >= 14) & (hue >= 100) & (hue <= 185) & (a < -6)
        soil = (chroma >= 8) & (hue >= 40) & (hue < 100) & (light < 75)
        reflection = (light > 55) & (chroma < 20)
        smooth = texture < 25
        lower = rows > horizon + 0.35 * (h - horizon)
        wet = lower & (texture > 90)  # sharp light/dark contrast of water in ruts near by
        ground = below & (green | soil | reflection | (smooth & lower) | wet)

        groups = np.full((h, w), NON_TRAVERSABLE, dtype=np.uint8)
        groups[ground] = TRAVERSABLE
        groups[sky] = SKY
        groups[artificial & ~sky] = OBSTACLE
        groups = _majority(groups, len(GROUPS), 5)
        groups[(groups == TRAVERSABLE) & ~below] = NON_TRAVERSABLE
        _ground_patches(groups, horizon + 0.15 * (h - horizon))
        return groups


#: numpy's rad2deg for float32: x * (180f / pi_f), which np.degrees itself computes
_DEGREES_PER_RADIAN = np.float32(180.0) / np.float32(np.pi)


def hue_degrees(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Lab hue angle in [0, 360): np.degrees(np.arctan2(b, a)) % 360, the same float32
    values in a third of the time (numpy's float remainder and rad2deg are slow here)."""
    hue = np.arctan2(b, a)
    hue *= _DEGREES_PER_RADIAN
    np.add(hue, 360.0, out=hue, where=hue < 0)   # arctan2 gives (-180, 180] degrees
    return hue


def shrink(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`image` averaged down to (width, height).

    OpenCV's area resize is fast only for an exact halving (about 2 ms for a 1920x1200
    frame); other ratios take its general path, 4-7 times slower. So the image is halved
    while the target is at most half of it, and a last step under 2x is linear
    interpolation over pixels that are already averages."""
    width, height = size
    while image.shape[1] >= 2 * width and image.shape[0] >= 2 * height:
        image = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2),
                           interpolation=cv2.INTER_AREA)
    if image.shape[:2] != (height, width):
        shrinking = image.shape[1] > width or image.shape[0] > height
        image = cv2.resize(image, (width, height),
                           interpolation=cv2.INTER_LINEAR if shrinking else cv2.INTER_AREA)
    return image


def work_images(rgb: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(small, mid): `rgb` at the working size, and at twice it, made once per frame for
    the built-in stage 1 (texture at mid, colour at small) and stage 2 (colour at small)."""
    work_w, work_h = size
    mid = shrink(rgb, (work_w * 2, work_h * 2))
    small = cv2.resize(mid, (work_w, work_h), interpolation=cv2.INTER_AREA)
    return small, mid


def _ground_patches(groups: np.ndarray, top_row: float) -> None:
    """Non-traversable blobs that stay well below the horizon become traversable (in place).

    Anything standing on the ground taller than the camera's height (trees, bushes, walls)
    crosses the horizon in the image; a dark or rough patch that lies wholly in the near
    ground (ruts, mud, shadows) does not.
    """
    count, components, stats, _ = cv2.connectedComponentsWithStats(
        (groups == NON_TRAVERSABLE).astype(np.uint8), connectivity=4)
    low = np.zeros(count, dtype=bool)
    low[1:] = stats[1:, cv2.CC_STAT_TOP] > top_row
    groups[np.take(low, components)] = TRAVERSABLE


def _connected_to_top(mask: np.ndarray) -> np.ndarray:
    count, found = cv2.connectedComponents(mask.astype(np.uint8), connectivity=4)
    components = np.asarray(found, dtype=np.int32)   # OpenCV's labels are int32: no copy
    if count <= 1:
        return np.zeros_like(mask, dtype=bool)
    touches_top = np.zeros(count, dtype=bool)
    touches_top[components[0][mask[0]]] = True
    touches_top[0] = False  # the background
    return np.take(touches_top, components)


def _horizon_row(sky: np.ndarray, height: int) -> float:
    """The row below which the sky does not reach (90th percentile of per-column sky bottoms)."""
    has_sky = sky.any(axis=0)
    if not has_sky.any():
        return 0.4 * height
    reversed_first = np.argmax(sky[::-1], axis=0)
    bottoms = (height - 1 - reversed_first)[has_sky]
    return float(np.clip(np.percentile(bottoms, 90), 0.15 * height, 0.75 * height))


IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def _torch_device(device: str) -> Any:
    import torch  # noqa: PLC0415 - optional (torch)

    try:
        resolved = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        raise Stage1Error(f'stage1.device {device!r} is not a torch device: {exc}') from exc
    if resolved.type == 'cuda' and not torch.cuda.is_available():
        raise Stage1Error(f'stage1.device {device!r} asked for CUDA, which is not available')
    return resolved


def _logits_to_groups(logits: Any, class_map: ClassMap, size: tuple[int, int]) -> np.ndarray:
    import torch  # noqa: PLC0415 - optional (torch)

    logits = torch.nn.functional.interpolate(logits.float(), size=(size[1], size[0]),
                                             mode='bilinear', align_corners=False)
    classes = logits.argmax(dim=1)[0].to('cpu').numpy()
    if classes.max(initial=0) > 255:
        raise Stage1Error(f'stage-1 network output class {int(classes.max())} > 255')
    return class_map.groups(classes)


class SegformerStage1:
    """A transformers semantic-segmentation checkpoint (SegFormer and the like) from a dir."""

    def __init__(self, weights: str, class_map: ClassMap, device: str = 'cpu') -> None:
        path = Path(weights)
        if not weights or not path.is_dir():
            raise Stage1Error(f'stage1.weights {weights!r}: no such checkpoint directory '
                              '(stage1.backend segformer needs a save_pretrained folder)')
        from transformers import AutoImageProcessor, AutoModelForSemanticSegmentation  # noqa: PLC0415 - optional

        self.device = _torch_device(device)
        try:
            self.processor = AutoImageProcessor.from_pretrained(str(path))
            self.model = AutoModelForSemanticSegmentation.from_pretrained(str(path))
        except (OSError, ValueError) as exc:
            raise Stage1Error(f'stage1.weights {weights!r}: cannot load: {exc}') from exc
        self.model.eval().to(self.device)
        self.class_map = class_map
        self.name = f'segformer {path.name} ({type(self.model).__name__}, {self.device})'

    def segment(self, rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        import torch  # noqa: PLC0415 - optional (torch)

        target = getattr(self.processor, 'size', None)
        if isinstance(target, dict) and {'height', 'width'} <= set(target):
            # resize with OpenCV first: the processor's own (PIL) resize of a full camera
            # frame costs several times more, and then has nothing left to do
            rgb = cv2.resize(rgb, (int(target['width']), int(target['height'])),
                             interpolation=cv2.INTER_AREA)
        inputs = self.processor(images=rgb, return_tensors='pt')
        with torch.inference_mode():
            logits = self.model(pixel_values=inputs['pixel_values'].to(self.device)).logits
        return _logits_to_groups(logits, self.class_map, size)


class TorchScriptStage1:
    """A TorchScript module: float 1x3xHxW normalised RGB in, 1xCxhxw logits out.

    Also accepts a dict with 'out' or 'logits' (torchvision, transformers style) or a tuple
    whose first element is the logits.
    """

    def __init__(self, weights: str, class_map: ClassMap, device: str = 'cpu', *,
                 input_size: tuple[int, int] = (1024, 640),
                 mean: tuple[float, ...] = IMAGENET_MEAN,
                 std: tuple[float, ...] = IMAGENET_STD) -> None:
        path = Path(weights)
        if not weights or not path.is_file():
            raise Stage1Error(f'stage1.weights {weights!r}: no such TorchScript file')
        import torch  # noqa: PLC0415 - optional (torch)

        self.device = _torch_device(device)
        try:
            with warnings.catch_warnings():  # torch 2.9+ calls TorchScript deprecated; it works
                warnings.simplefilter('ignore', FutureWarning)
                self.module = torch.jit.load(str(path), map_location=self.device).eval()
        except RuntimeError as exc:
            raise Stage1Error(f'stage1.weights {weights!r}: not a TorchScript module: '
                              f'{exc}') from exc
        self.class_map = class_map
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.mean = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
        self.name = f'torchscript {path.name} ({self.device})'

    def segment(self, rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        import torch  # noqa: PLC0415 - optional (torch)

        resized = cv2.resize(rgb, self.input_size, interpolation=cv2.INTER_AREA)
        tensor = torch.from_numpy(resized).permute(2, 0, 1)[None].float() / 255.0
        tensor = ((tensor - self.mean) / self.std).to(self.device)
        with torch.inference_mode():
            output = self.module(tensor)
        if isinstance(output, dict):
            output = output.get('out', output.get('logits'))
        elif isinstance(output, (tuple, list)):
            output = output[0]
        if not isinstance(output, torch.Tensor) or output.dim() != 4:
            raise Stage1Error('TorchScript stage 1 must return 1xCxHxW logits, got '
                              f'{type(output).__name__}')
        return _logits_to_groups(output, self.class_map, size)
