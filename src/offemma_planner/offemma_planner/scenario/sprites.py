"""What an obstacle looks like and how it is drawn into a camera frame.

A sprite is an RGBA image of the body seen from the side; it is drawn as an upright
billboard facing the camera, standing on its ground contact point: the bottom edge at the
projection of the footprint centre on the ground, the top at the projection of the same point
`height` above it, the width the footprint's widest extent at that distance, so it scales with
distance through the camera model. Rocks, poles and barriers are drawn procedurally from the
case seed; the person is cut from the real RELLIS-3D frame's labelled person pixels (the
largest connected region), never stored in the project.

Occlusion: the obstacle hides the ground behind it (on flat ground everything above its
contact row is farther). Where a label image of the source frame is known, upright things in
it (trees, bushes, people ...) hide the obstacle when they stand nearer: each connected body
of such pixels stands where its lowest pixel meets the ground, at that row's ground distance
(a simplification: bodies that merge in the image, a bush before a treeline, stand together).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from offemma_planner.core.camera import CameraModel
from offemma_planner.scenario.model import Obstacle

PIXELS_PER_METRE = 96
NEAR_M = 0.5   # bodies closer to the camera than this are not drawn


class SpriteError(ValueError):
    """A sprite that cannot be made (no person pixels in the label image, a bad file)."""


@dataclass(frozen=True)
class Sprite:
    """RGBA pixels (H, W, 4) of a body `width_m` wide and `height_m` tall."""

    rgba: np.ndarray

    def digest(self) -> str:
        h = hashlib.sha256()
        h.update(str(self.rgba.shape).encode())
        h.update(np.ascontiguousarray(self.rgba).tobytes())
        return h.hexdigest()


def _canvas(width_m: float, height_m: float) -> tuple[int, int]:
    return (max(4, round(width_m * PIXELS_PER_METRE)), max(4, round(height_m * PIXELS_PER_METRE)))


def _shade(base: np.ndarray, light: np.ndarray, rng: np.random.Generator,
           noise: float) -> np.ndarray:
    h, w = light.shape
    grain = rng.normal(0.0, noise, size=(h, w, 1))
    rgb = base[None, None, :] * light[..., None] + grain
    return np.clip(rgb, 0, 255).astype(np.uint8)


def rock_sprite(width_m: float, height_m: float, rng: np.random.Generator) -> Sprite:
    """A grey-brown boulder with an irregular outline, lit from above, flat on the ground."""
    w, h = _canvas(width_m, height_m)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    nx = (xx + 0.5) / w * 2.0 - 1.0            # -1..1 across
    ny = 1.0 - (yy + 0.5) / h                   # 0 at the ground, 1 at the top
    angle = np.arctan2(ny, nx)
    radius = np.ones_like(angle)
    for k in range(2, 6):
        radius += rng.uniform(-0.08, 0.08) * np.cos(k * angle + rng.uniform(0, 2 * math.pi))
    inside = np.hypot(nx, ny) <= np.clip(radius, 0.7, 1.1)
    inside[-1, :] |= np.abs(nx[-1, :]) < 0.8    # it rests on the ground along its base
    base = np.array([118, 110, 100], dtype=np.float64) * rng.uniform(0.85, 1.15)
    light = 0.55 + 0.5 * ny - 0.15 * nx
    rgb = _shade(base, light, rng, 9.0)
    alpha = np.where(inside, 255, 0).astype(np.uint8)
    return Sprite(np.dstack([rgb, alpha]))


def pole_sprite(width_m: float, height_m: float, rng: np.random.Generator) -> Sprite:
    """A weathered wooden post: a cylinder, shaded across its width."""
    w, h = _canvas(width_m, height_m)
    across = (np.arange(w) + 0.5) / w * 2.0 - 1.0
    light = np.tile(0.55 + 0.45 * np.sqrt(np.clip(1.0 - across ** 2, 0, 1)), (h, 1))
    base = np.array([120, 92, 62], dtype=np.float64) * rng.uniform(0.85, 1.1)
    rgb = _shade(base, light, rng, 7.0)
    return Sprite(np.dstack([rgb, np.full((h, w), 255, dtype=np.uint8)]))


def barrier_sprite(width_m: float, height_m: float, rng: np.random.Generator) -> Sprite:
    """A road barrier: a red-and-white striped board on two legs."""
    w, h = _canvas(width_m, height_m)
    yy, xx = np.mgrid[0:h, 0:w]
    board = yy < h * 0.45
    stripes = ((xx + yy) // max(4, w // 10)) % 2 == 0
    rgb = np.empty((h, w, 3), dtype=np.float64)
    rgb[...] = (200, 200, 200)
    rgb[board & stripes] = (205, 30, 30)
    rgb[board & ~stripes] = (240, 240, 235)
    legs = np.zeros((h, w), dtype=bool)
    leg = max(2, w // 14)
    for centre in (w // 6, w - w // 6):
        legs[:, max(0, centre - leg):centre + leg] = True
    rgb[~board] = (70, 70, 75)
    rgb += rng.normal(0.0, 5.0, size=rgb.shape)
    alpha = np.where(board | legs, 255, 0).astype(np.uint8)
    return Sprite(np.dstack([np.clip(rgb, 0, 255).astype(np.uint8), alpha]))


def walker_sprite(width_m: float, height_m: float, rng: np.random.Generator) -> Sprite:
    """A person-like figure (head, torso, arms, legs mid-stride) in dark clothes: the mover
    drawn when no RELLIS-3D person is given (a walker, not a sliding barrier)."""
    w, h = _canvas(width_m, height_m)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    nx = (xx + 0.5) / w * 2.0 - 1.0            # -1..1 across
    up = 1.0 - (yy + 0.5) / h                   # 0 at the feet, 1 at the top of the head
    head = np.hypot(nx / 0.28, (up - 0.9) / 0.075) <= 1.0
    torso = (np.abs(nx) <= 0.42 - 0.1 * (0.78 - up)) & (up >= 0.46) & (up <= 0.8)
    stride = rng.uniform(0.15, 0.3)
    legs = (up < 0.48) & ((np.abs(nx + stride * (0.48 - up) / 0.48 + 0.08) <= 0.13)
                          | (np.abs(nx - stride * (0.48 - up) / 0.48 - 0.08) <= 0.13))
    arms = (up >= 0.5) & (up <= 0.78) & (np.abs(np.abs(nx) - 0.5) <= 0.09)
    body = head | torso | legs | arms
    jacket = np.array(rng.choice([[40, 60, 120], [150, 40, 35], [60, 90, 50]]), dtype=float)
    rgb = np.empty((h, w, 3), dtype=np.float64)
    rgb[...] = jacket
    rgb[legs] = (45, 45, 55)
    rgb[head] = (200, 160, 130)
    rgb *= (0.75 + 0.3 * up - 0.1 * nx)[..., None]
    rgb += rng.normal(0.0, 5.0, size=rgb.shape)
    alpha = np.where(body, 255, 0).astype(np.uint8)
    return Sprite(np.dstack([np.clip(rgb, 0, 255).astype(np.uint8), alpha]))


def cart_sprite(width_m: float, height_m: float, rng: np.random.Generator) -> Sprite:
    """A utility vehicle seen from the side: a painted body and cab on two dark wheels."""
    w, h = _canvas(width_m, height_m)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    nx = (xx + 0.5) / w                         # 0..1 across
    up = 1.0 - (yy + 0.5) / h                   # 0 at the ground
    body = (up >= 0.18) & (up <= 0.55) & (nx >= 0.03) & (nx <= 0.97)
    cab = (up > 0.55) & (up <= 0.98) & (nx >= 0.35) & (nx <= 0.75)
    window = (up > 0.65) & (up <= 0.92) & (nx >= 0.4) & (nx <= 0.7)
    wheel_r = 0.2 * h
    wheels = np.zeros((h, w), dtype=bool)
    for centre in (0.2 * w, 0.8 * w):
        wheels |= np.hypot(xx - centre, yy - (h - wheel_r)) <= wheel_r
    paint = np.array(rng.choice([[190, 150, 40], [60, 110, 60], [170, 60, 40]]), dtype=float)
    rgb = np.empty((h, w, 3), dtype=np.float64)
    rgb[...] = paint
    rgb[window] = (90, 110, 130)
    rgb[wheels] = (30, 30, 30)
    rgb *= (0.7 + 0.4 * up)[..., None]
    rgb += rng.normal(0.0, 5.0, size=rgb.shape)
    alpha = np.where(body | cab | wheels, 255, 0).astype(np.uint8)
    return Sprite(np.dstack([np.clip(rgb, 0, 255).astype(np.uint8), alpha]))


def person_sprite(frame_dir: str | Path, label_ids: tuple[int, ...] = (17,)) -> Sprite:
    """The largest connected region of `label_ids` pixels of a RELLIS-3D frame, cut out.

    frame_dir holds one .jpg camera frame and its .png label image of raw RELLIS ids (the
    layout of RELLIS-3D's utils/example)."""
    folder = Path(frame_dir)
    labels = sorted(folder.glob('*.png'))
    images = sorted(folder.glob('*.jpg'))
    if not labels or not images:
        raise SpriteError(f'{folder}: needs a .jpg frame and its .png label image')
    label = cv2.imread(str(labels[0]), cv2.IMREAD_UNCHANGED)
    bgr = cv2.imread(str(images[0]), cv2.IMREAD_COLOR)
    if label is None or bgr is None or label.shape[:2] != bgr.shape[:2]:
        raise SpriteError(f'{folder}: cannot read the frame and label of the same size')
    if label.ndim == 3:
        label = label[:, :, 0]
    mask = np.isin(label, np.array(label_ids)).astype(np.uint8)
    count, regions, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count < 2:
        raise SpriteError(f'{labels[0]}: no pixels of label ids {list(label_ids)}')
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x, y, w, h = (int(stats[biggest, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                   cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
    rgb = cv2.cvtColor(bgr[y:y + h, x:x + w], cv2.COLOR_BGR2RGB)
    alpha = np.where(regions[y:y + h, x:x + w] == biggest, 255, 0).astype(np.uint8)
    return Sprite(np.dstack([rgb, alpha]))


def procedural_sprite(obstacle: Obstacle, seed: int) -> Sprite:
    rng = np.random.default_rng(seed)
    makers = {'rock': rock_sprite, 'pole': pole_sprite, 'barrier': barrier_sprite,
              'walker': walker_sprite, 'cart': cart_sprite}
    if obstacle.kind not in makers:
        raise SpriteError(f'no procedural sprite for {obstacle.kind!r}')
    return makers[obstacle.kind](obstacle.width, obstacle.height, rng)


@dataclass(frozen=True)
class Placed:
    """Where a body lands in the image: its box (u0, v0, u1, v1; u1, v1 exclusive, may lie
    outside the image) and its distance along the optical axis."""

    box: tuple[int, int, int, int]
    depth: float


def to_base(points_odom: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """(n, 2) odometry-frame points in base_link at `pose` (x, y, yaw)."""
    x0, y0, yaw0 = pose
    c, s = math.cos(yaw0), math.sin(yaw0)
    d = np.asarray(points_odom, dtype=float).reshape(-1, 2) - np.array([x0, y0])
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def optical_depth(camera: CameraModel, points_base: np.ndarray) -> np.ndarray:
    """Distance along the camera's optical axis of (n, 3) base_link points."""
    rel = np.asarray(points_base, dtype=float).reshape(-1, 3) - np.array(
        [camera.mount_x, camera.mount_y, camera.mount_z])
    fwd = np.array([math.cos(camera.pitch), 0.0, -math.sin(camera.pitch)])
    return rel @ fwd


def place_in_image(camera: CameraModel, obstacle: Obstacle, stamp: float,
                   pose: tuple[float, float, float]) -> Placed | None:
    """The billboard's image box at `stamp` seen from `pose`; None if absent or behind."""
    if not bool(obstacle.present(stamp)):
        return None
    (cx, cy), = to_base(obstacle.centre_at(stamp), pose)
    ray = np.array([cx - camera.mount_x, cy - camera.mount_y])
    norm = float(np.hypot(*ray))
    if norm < 1e-6:
        return None
    side = np.array([-ray[1], ray[0]]) / norm * (obstacle.width / 2.0)
    corners = np.array([[cx + side[0], cy + side[1], 0.0], [cx - side[0], cy - side[1], 0.0],
                        [cx, cy, 0.0], [cx, cy, obstacle.height]])
    depth = float(optical_depth(camera, corners[2:3])[0])
    if depth < NEAR_M:
        return None
    uv, in_front = camera.project(corners)
    if not bool(np.all(in_front)):
        return None
    u0, u1 = sorted((float(uv[0, 0]), float(uv[1, 0])))
    v0, v1 = float(uv[3, 1]), float(uv[2, 1])
    box = (math.floor(u0 + 0.5), math.floor(v0 + 0.5), math.floor(u1 + 0.5),
           math.floor(v1 + 0.5))
    if box[2] <= box[0] or box[3] <= box[1]:
        return None
    return Placed(box=box, depth=depth)


def visible_fraction(camera: CameraModel, obstacle: Obstacle, stamp: float,
                     pose: tuple[float, float, float]) -> float:
    """The share of the drawn billboard's box (place_in_image) that lies inside the image:
    0 when it is absent, behind the camera or too near."""
    placed = place_in_image(camera, obstacle, stamp, pose)
    if placed is None:
        return 0.0
    u0, v0, u1, v1 = placed.box
    inside_u = max(0, min(u1, camera.width) - max(u0, 0))
    inside_v = max(0, min(v1, camera.height) - max(v0, 0))
    return inside_u * inside_v / float((u1 - u0) * (v1 - v0))


def ground_depth_by_row(camera: CameraModel) -> np.ndarray:
    """(H,) optical-axis distance of the flat ground seen in each image row (inf above the
    horizon)."""
    b = (np.arange(camera.height, dtype=np.float64) + 0.5 - camera.cy) / camera.fy
    down = math.sin(camera.pitch) + b * math.cos(camera.pitch)
    with np.errstate(divide='ignore'):
        return np.where(down > 1e-9, camera.mount_z / np.where(down > 1e-9, down, 1.0), np.inf)


def occluder_depth(standing: np.ndarray, camera: CameraModel) -> np.ndarray:
    """(H, W) distance of upright things from a boolean mask of their pixels (inf elsewhere):
    each connected body stands where its lowest pixel meets the ground (one that never
    reaches below the horizon is farther than anything drawn)."""
    ground = ground_depth_by_row(camera)
    depth = np.full(standing.shape, np.inf)
    if not standing.any():
        return depth
    _, regions, stats, _ = cv2.connectedComponentsWithStats(standing.astype(np.uint8),
                                                            connectivity=8)
    bottom = stats[:, cv2.CC_STAT_TOP] + stats[:, cv2.CC_STAT_HEIGHT] - 1
    depth[standing] = ground[bottom][regions[standing]]
    return depth


def draw(rgb: np.ndarray, camera: CameraModel, obstacle: Obstacle, sprite: Sprite, *,
         stamp: float, pose: tuple[float, float, float],
         occluders: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The frame with the obstacle drawn in, and the mask of its visible pixels.

    occluders: (H, W) distances of upright things (occluder_depth), or None."""
    out = rgb.copy()
    mask = np.zeros(rgb.shape[:2], dtype=bool)
    placed = place_in_image(camera, obstacle, stamp, pose)
    if placed is None:
        return out, mask
    u0, v0, u1, v1 = placed.box
    width, height = u1 - u0, v1 - v0
    src_h, src_w = sprite.rgba.shape[:2]
    interp = cv2.INTER_AREA if width < src_w and height < src_h else cv2.INTER_LINEAR
    scaled = cv2.resize(sprite.rgba, (width, height), interpolation=interp)
    h_img, w_img = rgb.shape[:2]
    cu0, cv0, cu1, cv1 = max(u0, 0), max(v0, 0), min(u1, w_img), min(v1, h_img)
    if cu1 <= cu0 or cv1 <= cv0:
        return out, mask
    part = scaled[cv0 - v0:cv1 - v0, cu0 - u0:cu1 - u0]
    alpha = part[:, :, 3].astype(np.float32) / 255.0
    if occluders is not None:
        alpha = np.where(occluders[cv0:cv1, cu0:cu1] < placed.depth, 0.0, alpha)
    region = out[cv0:cv1, cu0:cu1].astype(np.float32)
    blended = region * (1.0 - alpha[..., None]) + part[:, :, :3].astype(np.float32) \
        * alpha[..., None]
    out[cv0:cv1, cu0:cu1] = np.clip(blended + 0.5, 0, 255).astype(np.uint8)
    mask[cv0:cv1, cu0:cu1] = alpha >= 0.5
    return out, mask
