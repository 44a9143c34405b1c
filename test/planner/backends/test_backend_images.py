"""Image preparation for the model backends: pixel budget, aspect ratio, data URLs."""

from __future__ import annotations

import base64
import io

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image

from offemma_planner.backends.base import BackendError
from offemma_planner.backends.images import fitted, fitted_size, to_data_url, to_pil


@given(st.integers(1, 5000), st.integers(1, 5000), st.integers(1, 4_000_000))
def test_fitted_size_respects_the_budget_and_keeps_the_aspect(
        width: int, height: int, budget: int) -> None:
    new_width, new_height = fitted_size(width, height, budget)
    assert 1 <= new_width <= width and 1 <= new_height <= height
    if width * height <= budget:
        assert (new_width, new_height) == (width, height)
    else:
        assert new_width * new_height <= max(budget, 1) or min(new_width, new_height) == 1
        if min(new_width, new_height) >= 20:
            assert abs(new_width / new_height - width / height) / (width / height) < 0.1


def test_camera_frame_fits_qwen_budget() -> None:
    frame = np.zeros((1200, 1920, 3), dtype=np.uint8)
    frame[:, :960] = (0, 102, 0)  # grass green, exact colours must survive
    pil = to_pil(frame, 1003520)
    assert pil.size[0] * pil.size[1] <= 1003520
    assert pil.size == fitted_size(1920, 1200, 1003520)
    assert pil.getpixel((10, 10)) == (0, 102, 0)
    small = np.zeros((10, 12, 3), dtype=np.uint8)
    assert to_pil(small).size == (12, 10)  # small images are not touched


def test_data_urls() -> None:
    image = np.random.default_rng(0).integers(0, 256, size=(20, 30, 3), dtype=np.uint8)
    png = to_data_url(image)
    assert png.startswith('data:image/png;base64,')
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(png.split(',', 1)[1]))))
    np.testing.assert_array_equal(decoded, image)
    jpeg = to_data_url(image, image_format='JPEG')
    assert jpeg.startswith('data:image/jpeg;base64,')
    assert Image.open(io.BytesIO(base64.b64decode(jpeg.split(',', 1)[1]))).size == (30, 20)
    with pytest.raises(BackendError, match='image_format'):
        to_data_url(image, image_format='gif')


@pytest.mark.parametrize(('image', 'message'), [
    (np.zeros((4, 4, 3), dtype=np.float32), 'uint8'),
    (np.zeros((4, 4, 4), dtype=np.uint8), 'HxWx3'),
    (np.zeros((4, 4), dtype=np.uint8), 'HxWx3'),
    (np.zeros((0, 4, 3), dtype=np.uint8), 'empty'),
    ([[0, 0, 0]], 'numpy'),
])
def test_bad_images(image: object, message: str) -> None:
    with pytest.raises(BackendError, match=message):
        to_pil(image)  # type: ignore[arg-type]


def test_a_frame_over_the_budget_is_area_averaged_and_its_png_is_lossless() -> None:
    # a 2x2 checkerboard of black and white, shrunk to half per side: area averaging gives
    # mid grey everywhere (a point-sampling or ringing filter would not)
    board = np.zeros((400, 600, 3), dtype=np.uint8)
    board[0::2, 0::2] = 255
    board[1::2, 1::2] = 255
    small = fitted(board, 300 * 200)
    assert small.shape == (200, 300, 3)
    assert np.abs(small.astype(int) - 128).max() <= 1
    url = to_data_url(board, 300 * 200)
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(',', 1)[1]))))
    np.testing.assert_array_equal(decoded, small)
