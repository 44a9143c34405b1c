"""The vehicle's front camera: pinhole intrinsics and its mount on base_link.

One model for everything that maps between the ground and the image: the bag generator and
the scenario builder render with it, the replay's plots draw paths with it, the plan guard
projects footprints with it. Plain numpy, no ROS, no OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

# RELLIS-3D pylon camera (1920x1200), from its camera_info.
RELLIS_WIDTH = 1920
RELLIS_HEIGHT = 1200
RELLIS_FX, RELLIS_FY = 2813.643275, 2808.326079
RELLIS_CX, RELLIS_CY = 969.285772, 624.049972
RELLIS_DISTORTION = (-0.134313, -0.025905, 0.002181, 0.00084, 0.0)

# Camera mount on base_link (metres, radians; pitch > 0 looks down).
MOUNT_X, MOUNT_Y, MOUNT_Z, MOUNT_PITCH = 0.3, 0.0, 0.7, 0.0


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics plus the camera's pose on base_link (x forward, y left, z up)."""

    width: int = RELLIS_WIDTH
    height: int = RELLIS_HEIGHT
    fx: float = RELLIS_FX
    fy: float = RELLIS_FY
    cx: float = RELLIS_CX
    cy: float = RELLIS_CY
    mount_x: float = MOUNT_X
    mount_y: float = MOUNT_Y
    mount_z: float = MOUNT_Z
    pitch: float = MOUNT_PITCH

    @classmethod
    def rellis(cls, width: int = RELLIS_WIDTH, height: int = RELLIS_HEIGHT) -> CameraModel:
        """The RELLIS camera, intrinsics scaled to another resolution."""
        sx, sy = width / RELLIS_WIDTH, height / RELLIS_HEIGHT
        return cls(width=width, height=height, fx=RELLIS_FX * sx, fy=RELLIS_FY * sy,
                   cx=RELLIS_CX * sx, cy=RELLIS_CY * sy)

    def with_intrinsics(self, k: np.ndarray | list[float], width: int, height: int
                        ) -> CameraModel:
        """The same mount with a camera_info's K (row-major 3x3)."""
        k = np.asarray(k, dtype=float).reshape(3, 3)
        return CameraModel(width=width, height=height, fx=float(k[0, 0]), fy=float(k[1, 1]),
                           cx=float(k[0, 2]), cy=float(k[1, 2]), mount_x=self.mount_x,
                           mount_y=self.mount_y, mount_z=self.mount_z, pitch=self.pitch)

    @property
    def k(self) -> list[float]:
        return [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]

    def _axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera forward, left and up axes in base_link."""
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        return np.array([c, 0.0, -s]), np.array([0.0, 1.0, 0.0]), np.array([s, 0.0, c])

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) unnormalised ray directions of every pixel centre, in base_link."""
        u = (np.arange(self.width, dtype=np.float64) + 0.5 - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float64) + 0.5 - self.cy) / self.fy
        fwd, left, up = self._axes()
        a, b = np.meshgrid(u, v)
        return (fwd[None, None, :] - a[..., None] * left[None, None, :]
                - b[..., None] * up[None, None, :])

    def project(self, points_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel (u, v) of (n, 3) base_link points, and a mask of those in front of the camera."""
        pts = np.asarray(points_base, dtype=float).reshape(-1, 3)
        rel = pts - np.array([self.mount_x, self.mount_y, self.mount_z])
        fwd, left, up = self._axes()
        depth, lateral, vertical = rel @ fwd, rel @ left, rel @ up
        in_front = depth > 0.05
        safe = np.where(in_front, depth, 1.0)
        uv = np.stack([self.cx + self.fx * (-lateral / safe),
                       self.cy + self.fy * (-vertical / safe)], axis=1)
        return uv, in_front

    @classmethod
    def from_mount(cls, mount: Mapping[str, Any], base: CameraModel | None = None
                   ) -> CameraModel:
        """base (the RELLIS camera by default) with the x, y, z, pitch of a camera_mount
        config section; keys left out keep base's values."""
        base = base or cls.rellis()
        return cls(width=base.width, height=base.height, fx=base.fx, fy=base.fy, cx=base.cx,
                   cy=base.cy, mount_x=float(mount.get('x', base.mount_x)),
                   mount_y=float(mount.get('y', base.mount_y)),
                   mount_z=float(mount.get('z', base.mount_z)),
                   pitch=float(mount.get('pitch', base.pitch)))


def ground_under_pixels(camera: CameraModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W) base_link x and y of the flat ground seen at each pixel centre, and a mask of
    the pixels that see the ground at all (those at or above the horizon do not; their x, y
    are 0). For painting hand-made labels and scenes in ground coordinates."""
    rays = camera.pixel_rays()
    down = -rays[..., 2]
    on_ground = down > 1e-9
    reach = np.where(on_ground, camera.mount_z / np.where(on_ground, down, 1.0), 0.0)
    x = np.where(on_ground, camera.mount_x + reach * rays[..., 0], 0.0)
    y = np.where(on_ground, camera.mount_y + reach * rays[..., 1], 0.0)
    return x, y, on_ground
