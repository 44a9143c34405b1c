"""Sprites: the person cut from the real RELLIS-3D frame, and occlusion by nearer things."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from offemma_planner.core.camera import CameraModel
from offemma_planner.scenario.model import Obstacle
from offemma_planner.scenario.sprites import (
    draw,
    ground_depth_by_row,
    occluder_depth,
    person_sprite,
    rock_sprite,
)

PERSON = 17


def rellis_frame(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    rgb = cv2.cvtColor(cv2.imread(str(next(folder.glob('*.jpg')))), cv2.COLOR_BGR2RGB)
    label = cv2.imread(str(next(folder.glob('*.png'))), cv2.IMREAD_UNCHANGED)
    return rgb, label


def test_person_is_cut_from_the_labelled_pixels(rellis_example: Path):
    sprite = person_sprite(rellis_example, (PERSON,))
    _, label = rellis_frame(rellis_example)
    alpha = sprite.rgba[:, :, 3] > 0
    # taller than wide, opaque exactly where the label says person (the largest region)
    h, w = alpha.shape
    assert h > w > 5
    assert 0.3 < alpha.mean() < 0.95
    assert alpha.sum() <= int((label == PERSON).sum())
    assert sprite.digest() == person_sprite(rellis_example, (PERSON,)).digest()


def test_nearer_upright_things_hide_the_obstacle(rellis_example: Path):
    rgb, label = rellis_frame(rellis_example)
    camera = CameraModel.rellis()
    person = label == PERSON
    rows, cols = np.nonzero(person)
    foot_row = int(rows.max())
    person_depth = float(ground_depth_by_row(camera)[foot_row])
    depth = occluder_depth(person, camera)
    # the person stands where their lowest pixel (the feet) meets the ground
    assert np.allclose(depth[person], person_depth)
    assert 5.0 < person_depth < 15.0
    assert np.isinf(depth[~person]).all()
    # a 3 m wide rock straight behind the person (same bearing, twice as far) is hidden
    # where the person is and drawn around them; one in front of them hides them
    u = float(cols.mean())
    bearing = -(u - camera.cx) / camera.fx
    sprite = rock_sprite(3.0, 2.5, np.random.default_rng(0))

    def rock_at(distance: float) -> Obstacle:
        x = camera.mount_x + distance
        return Obstacle(kind='rock', x=x, y=bearing * distance, t_ref=0.0, height=2.5,
                        radius=1.5)

    behind, mask = draw(rgb, camera, rock_at(2.0 * person_depth), sprite, stamp=0.0,
                        pose=(0.0, 0.0, 0.0), occluders=depth)
    assert mask.any()
    assert not (mask & person).any()
    assert np.array_equal(behind[person], rgb[person])
    in_front, mask = draw(rgb, camera, rock_at(0.5 * person_depth), sprite, stamp=0.0,
                          pose=(0.0, 0.0, 0.0), occluders=depth)
    assert (mask & person).sum() > 0.5 * person.sum()
    assert not np.array_equal(in_front[mask & person], rgb[mask & person])
