"""Synthetic scenes with known regions, shared by the VP-Block tests."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

SKY_RGB = (135, 185, 245)
GRASS_RGB = (70, 150, 40)
TRACK_RGB = (120, 80, 45)
PUDDLE_RGB = (175, 215, 225)
BOX_RGB = (210, 25, 30)
TREE_RGB = (50, 45, 40)


@dataclass(frozen=True)
class Scene:
    rgb: np.ndarray
    regions: dict[str, np.ndarray]  # name -> bool mask of the pixels that are surely that
    rellis: np.ndarray  # the scene's label in raw RELLIS-3D ids (for training and scoring)


def make_scene(width: int = 480, height: int = 300, seed: int = 0) -> Scene:
    """Sky band, green grass, a brown track with a cyan-ish puddle, a red box, a dark tree."""
    rng = np.random.default_rng(seed)
    rgb = np.zeros((height, width, 3), dtype=np.float32)
    rows = np.arange(height)[:, None]
    cols = np.arange(width)[None, :]
    horizon = int(0.37 * height)
    sky = np.broadcast_to(rows < horizon, (height, width))
    rgb[sky] = SKY_RGB
    ground = ~sky
    rgb[ground] = GRASS_RGB
    # the track widens towards the bottom, centred
    half = 0.04 * width + (rows - horizon) * 0.45 * width / height
    track = ground & (np.abs(cols - width / 2) < half)
    rgb[track] = TRACK_RGB
    puddle = ((cols - width / 2) / (0.09 * width)) ** 2 + \
        ((rows - 0.8 * height) / (0.08 * height)) ** 2 < 1.0
    rgb[puddle] = PUDDLE_RGB
    box = (rows > 0.5 * height) & (rows < 0.68 * height) & (cols > 0.78 * width) & \
        (cols < 0.9 * width)
    rgb[box] = BOX_RGB
    tree = (rows > 0.12 * height) & (rows < 0.55 * height) & (cols < 0.16 * width)
    rgb[tree] = TREE_RGB
    noise = rng.normal(0.0, 6.0, size=rgb.shape)
    noise[tree] = rng.normal(0.0, 45.0, size=(int(tree.sum()), 3))  # bark and leaves
    image = np.clip(rgb + noise, 0, 255).astype(np.uint8)
    image = cv2.GaussianBlur(image, (3, 3), 0)

    def core(mask: np.ndarray) -> np.ndarray:
        """The region shrunk by a margin, where a label must be right."""
        eroded = cv2.erode(mask.astype(np.uint8), np.ones((15, 15), np.uint8))
        return eroded.astype(bool)

    rellis = np.full((height, width), 3, dtype=np.uint8)  # grass
    rellis[sky] = 7
    rellis[track] = 1  # dirt
    rellis[puddle] = 31
    rellis[box] = 9  # object
    rellis[tree] = 4
    return Scene(rgb=image, rellis=rellis, regions={
        'sky': core(sky & ~tree),
        'grass': core(ground & ~track & ~box & ~tree),
        'dirt_mud': core(track & ~puddle),
        'puddle': core(puddle),
        'obstacle': core(box),
        'non_traversable': core(tree),
    })


@pytest.fixture(scope='session')
def scene() -> Scene:
    return make_scene()
