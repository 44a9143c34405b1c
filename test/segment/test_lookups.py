"""The segmenter's table lookups give exactly the values of the numpy formulas they replace."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from offemma_msgs_py.legend import load_legend
from offemma_segment.stage1 import hue_degrees
from offemma_segment.stage2 import rgb_to_lab


def lab_by_formula(rgb: np.ndarray) -> np.ndarray:
    """OpenCV's 8-bit Lab scaled in numpy, channel by channel (rgb_to_lab before its table)."""
    flat = np.ascontiguousarray(rgb.reshape(1, -1, 3), dtype=np.uint8)
    lab = cv2.cvtColor(flat, cv2.COLOR_RGB2LAB).reshape(rgb.shape).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0
    lab[..., 1:] -= 128.0
    return lab


@pytest.mark.parametrize('shape', [(200, 320, 3), (4000, 3), (1, 1, 3), (7, 3, 3)])
def test_rgb_to_lab_is_the_formula(shape: tuple[int, ...]) -> None:
    rgb = np.random.default_rng(len(shape)).integers(0, 256, shape, dtype=np.uint8)
    lab = rgb_to_lab(rgb)
    assert lab.dtype == np.float32 and lab.shape == rgb.shape
    assert np.array_equal(lab, lab_by_formula(rgb))


def test_rgb_to_lab_of_every_grey_and_primary() -> None:
    levels = np.arange(256, dtype=np.uint8)
    zeros = np.zeros_like(levels)
    rgb = np.concatenate([np.stack([levels] * 3, axis=1), np.stack([levels, zeros, zeros], 1),
                          np.stack([zeros, levels, zeros], 1), np.stack([zeros, zeros, levels], 1)])
    lab = rgb_to_lab(rgb)
    assert np.array_equal(lab, lab_by_formula(rgb))
    assert lab[0, 0] == 0.0 and lab[255, 0] == pytest.approx(100.0)   # black and white


def test_hue_degrees_is_degrees_of_arctan2_modulo_360() -> None:
    rng = np.random.default_rng(5)
    a = (rng.standard_normal(50_000) * 40).astype(np.float32)
    b = (rng.standard_normal(50_000) * 40).astype(np.float32)
    # the axes, signed zeros and tiny angles either side of 0 and 180 degrees
    a[:8] = np.array([0, -0.0, 1, -1, 0, 0, 1e-30, -1e-30], np.float32)
    b[:8] = np.array([0, 0, 0, 0, 1, -1, -1e-30, -1e-30], np.float32)
    hue = hue_degrees(a, b)
    reference = np.degrees(np.arctan2(b, a)) % 360.0
    assert hue.dtype == np.float32
    assert np.array_equal(hue, reference)
    assert hue.min() >= 0.0 and hue.max() < 360.0


def test_colorize_is_the_palette_indexed() -> None:
    legend = load_legend()
    ids = np.random.default_rng(2).integers(0, 256, (37, 53), dtype=np.uint8)
    ids[0, :len(legend.labels)] = [label.id for label in legend.labels]
    mask = legend.colorize(ids)
    assert mask.dtype == np.uint8 and mask.shape == (37, 53, 3)
    assert np.array_equal(mask, legend.palette[ids])
    wider = ids.astype(np.int64)   # other dtypes and shapes index the palette as before
    assert np.array_equal(legend.colorize(wider), legend.palette[wider])
    assert np.array_equal(legend.colorize(ids[0]), legend.palette[ids[0]])
    for view in (ids.T, ids[::2, ::3]):   # views that are not contiguous
        assert np.array_equal(legend.colorize(view), legend.palette[view])
