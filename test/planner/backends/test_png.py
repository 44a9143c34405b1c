"""The model image's PNG writer: what decoders read back is exactly the array written."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
from PIL import Image

from offemma_planner.backends.png import SIGNATURE, encode_png, up_filtered


@pytest.mark.parametrize('shape', [(1, 1, 3), (2, 3, 3), (37, 51, 3), (120, 200, 3)])
def test_pil_and_opencv_read_back_the_array(shape: tuple[int, int, int]) -> None:
    rgb = np.random.default_rng(sum(shape)).integers(0, 256, shape, dtype=np.uint8)
    data = encode_png(rgb)
    assert data.startswith(SIGNATURE)
    with Image.open(io.BytesIO(data)) as image:
        assert image.mode == 'RGB'
        np.testing.assert_array_equal(np.asarray(image), rgb)
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(bgr[..., ::-1], rgb)


def test_a_view_of_a_larger_array_is_written_as_its_own_pixels() -> None:
    frame = np.random.default_rng(1).integers(0, 256, (40, 60, 3), dtype=np.uint8)
    view = frame[5:25, 10:50]
    with Image.open(io.BytesIO(encode_png(view))) as image:
        np.testing.assert_array_equal(np.asarray(image), view)


def test_the_up_filter_undoes_to_the_rows() -> None:
    rgb = np.random.default_rng(2).integers(0, 256, (6, 4, 3), dtype=np.uint8)
    filtered = up_filtered(rgb)
    assert (filtered[:, 0] == 2).all()
    rows = np.cumsum(filtered[:, 1:].astype(np.int64), axis=0) % 256  # undo row by row
    np.testing.assert_array_equal(rows, rgb.reshape(6, -1))


def test_flat_colour_regions_compress() -> None:
    rgb = np.zeros((400, 600, 3), dtype=np.uint8)
    rgb[:, 300:] = (200, 30, 90)
    data = encode_png(rgb)
    assert len(data) < rgb.nbytes / 50
    assert data[-8:-4] == b'IEND'


@pytest.mark.parametrize('bad', [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 3), np.float32),
                                 np.zeros((0, 4, 3), np.uint8), np.zeros((4, 4, 4), np.uint8)])
def test_anything_but_rgb8_is_refused(bad: np.ndarray) -> None:
    with pytest.raises(ValueError, match='HxWx3 uint8'):
        encode_png(bad)
