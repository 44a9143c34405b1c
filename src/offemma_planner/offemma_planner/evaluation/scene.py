"""A pinhole camera on the vehicle and a rendered off-road scene for generated bags.

The camera model (offemma_planner.core.camera) is shared by the generator, which renders what the
camera sees, and by the plots, which draw paths into camera images. The scene
is world-fixed: a ground texture (grass, a dirt track along the drive with ruts, mud and
puddles) looked up per pixel through the ground-plane intersection of each pixel's ray, a
treeline and sky above the horizon. Everything is vectorised numpy plus one cv2.remap, so a
1920x1200 frame takes a few tens of milliseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from offemma_planner.core.camera import RELLIS_DISTORTION, CameraModel

__all__ = ['RELLIS_DISTORTION', 'CameraModel', 'SceneRenderer', 'SceneSpec']

# Scene colours (RGB): chosen to look like RELLIS-3D's trails and to compress well.
SKY_HORIZON = np.array([205, 222, 238], dtype=np.float32)
SKY_ZENITH = np.array([105, 150, 212], dtype=np.float32)
TREES = np.array([38, 62, 34], dtype=np.uint8)
GRASS = np.array([78, 116, 46], dtype=np.uint8)
GRASS_DARK = np.array([62, 98, 38], dtype=np.uint8)
DIRT = np.array([128, 102, 74], dtype=np.uint8)
RUT = np.array([98, 78, 58], dtype=np.uint8)
MUD = np.array([86, 64, 42], dtype=np.uint8)
PUDDLE = np.array([122, 136, 146], dtype=np.uint8)


@dataclass(frozen=True)
class SceneSpec:
    """What the ground texture holds; track_xy is the drive's centreline in the world."""

    track_xy: np.ndarray
    seed: int = 0
    track_width_m: float = 3.2
    resolution_m: float = 0.04
    margin_m: float = 45.0
    forest_radius_m: float = 70.0
    patches_per_100m: float = 8.0


class SceneRenderer:
    """Renders the view of a CameraModel at a world pose (x, y, yaw) of base_link."""

    def __init__(self, camera: CameraModel, spec: SceneSpec) -> None:
        self.camera = camera
        self.spec = spec
        rng = np.random.default_rng(spec.seed)
        self._texture, self._origin = _ground_texture(spec, rng)
        rays = camera.pixel_rays()
        down = -rays[..., 2]
        ground = down > 1e-6
        reach = np.where(ground, camera.mount_z / np.where(ground, down, 1.0), 0.0)
        self._gx = (camera.mount_x + reach * rays[..., 0]).astype(np.float32)
        self._gy = (camera.mount_y + reach * rays[..., 1]).astype(np.float32)
        distance = np.hypot(self._gx, self._gy)
        self._ground = ground & (distance < spec.forest_radius_m) & (reach > 0)
        horizontal = np.hypot(rays[..., 0], rays[..., 1])
        self._elevation = np.arctan2(rays[..., 2], horizontal).astype(np.float32)
        self._azimuth = np.arctan2(rays[..., 1], rays[..., 0]).astype(np.float32)
        span = np.clip(self._elevation / 0.6, 0.0, 1.0)[..., None]
        self._sky = ((1.0 - span) * SKY_HORIZON + span * SKY_ZENITH).astype(np.uint8)
        self._tree_phase = rng.uniform(0, 2 * math.pi, size=3)

    def render(self, x: float, y: float, yaw: float) -> np.ndarray:
        """(H, W, 3) uint8 RGB view from base_link at world pose (x, y, yaw)."""
        c, s = math.cos(yaw), math.sin(yaw)
        res = self.spec.resolution_m
        wx = x + c * self._gx - s * self._gy
        wy = y + s * self._gx + c * self._gy
        map_x = ((wx - self._origin[0]) / res).astype(np.float32)
        map_y = ((wy - self._origin[1]) / res).astype(np.float32)
        ground = cv2.remap(self._texture, map_x, map_y, interpolation=cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=GRASS.tolist())
        azimuth = self._azimuth + yaw
        p = self._tree_phase
        treeline = (0.035 + 0.012 * np.sin(3 * azimuth + p[0]) + 0.008 * np.sin(7 * azimuth + p[1])
                    + 0.004 * np.sin(17 * azimuth + p[2]))
        image = np.where((self._elevation < treeline)[..., None], TREES, self._sky)
        return np.where(self._ground[..., None], ground, image)


def _ground_texture(spec: SceneSpec, rng: np.random.Generator
                    ) -> tuple[np.ndarray, tuple[float, float]]:
    """The world's ground as an RGB raster and the world (x, y) of its pixel (0, 0)."""
    track = np.asarray(spec.track_xy, dtype=float).reshape(-1, 2)
    lo = track.min(axis=0) - spec.margin_m
    hi = track.max(axis=0) + spec.margin_m
    res = spec.resolution_m
    width, height = (np.ceil((hi - lo) / res).astype(int) + 1).tolist()
    texture = np.empty((height, width, 3), dtype=np.uint8)
    texture[:] = GRASS

    def px(points: np.ndarray) -> np.ndarray:
        return np.round((points - lo) / res).astype(np.int32).reshape(-1, 1, 2)

    # darker grass tussocks, world-fixed blobs
    area = (hi - lo).prod()
    for _ in range(int(area / 60)):
        centre = lo + rng.uniform(0, 1, 2) * (hi - lo)
        axes = rng.uniform(0.3, 1.5, 2) / res
        cv2.ellipse(texture, tuple(px(centre)[0, 0].tolist()), tuple(axes.astype(int).tolist()),
                    float(rng.uniform(0, 180)), 0, 360, GRASS_DARK.tolist(), -1)
    half = spec.track_width_m / 2
    cv2.polylines(texture, [px(track)], False, DIRT.tolist(), int(2 * half / res),
                  lineType=cv2.LINE_8)
    heading = np.gradient(track, axis=0)
    normal = np.stack([-heading[:, 1], heading[:, 0]], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-9)
    for side in (-0.75, 0.75):
        cv2.polylines(texture, [px(track + side * normal)], False, RUT.tolist(),
                      max(1, int(0.25 / res)), lineType=cv2.LINE_8)
    length = float(np.linalg.norm(np.diff(track, axis=0), axis=1).sum())
    for _ in range(max(2, int(length / 100 * spec.patches_per_100m))):
        i = int(rng.integers(0, len(track)))
        offset = rng.uniform(-1.6, 1.6) * half
        centre = track[i] + offset * normal[i]
        axes = rng.uniform([0.5, 0.3], [1.6, 0.9]) / res
        angle = math.degrees(math.atan2(heading[i, 1], heading[i, 0]))
        colour = PUDDLE if rng.uniform() < 0.45 else MUD
        cv2.ellipse(texture, tuple(px(centre)[0, 0].tolist()), tuple(axes.astype(int).tolist()),
                    angle, 0, 360, colour.tolist(), -1)
    return texture, (float(lo[0]), float(lo[1]))
