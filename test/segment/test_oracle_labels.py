"""Oracle labels (a scenario's ground-truth obstacles) replace stage 1's classes where given."""

from __future__ import annotations

import numpy as np
import pytest

from offemma_segment.pipeline import VisualPromptPipeline

GRASS_RGB, OBSTACLE = (80, 120, 50), 7


def test_oracle_obstacles_replace_stage_1_and_the_rest_stays_its_own() -> None:
    pipeline = VisualPromptPipeline()
    rgb = np.full((300, 480, 3), GRASS_RGB, np.uint8)
    rgb[:60] = (170, 200, 240)                       # sky
    oracle = np.zeros((300, 480), np.uint8)
    oracle[150:250, 200:260] = OBSTACLE
    own = pipeline.segment(rgb).labels
    assert not np.any(own == OBSTACLE)
    labels = pipeline.segment(rgb, oracle_labels=oracle).labels
    assert np.all(labels[155:245, 205:255] == OBSTACLE)
    outside = oracle == 0
    outside[145:255, 195:265] = False                # the block's edge at working size
    np.testing.assert_array_equal(labels[outside], own[outside])


def test_oracle_labels_of_the_wrong_kind_are_one_clear_error() -> None:
    pipeline = VisualPromptPipeline()
    rgb = np.full((300, 480, 3), GRASS_RGB, np.uint8)
    with pytest.raises(ValueError, match='oracle labels must be HxW uint8'):
        pipeline.segment(rgb, oracle_labels=np.zeros((300, 480, 3), np.uint8))
