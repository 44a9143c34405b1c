"""The working images: exact sizes for any frame, and area averaging where they shrink."""

from __future__ import annotations

import numpy as np
import pytest

from offemma_segment.stage1 import _majority, shrink, work_images


@pytest.mark.parametrize(('frame', 'size'), [((1200, 1920), (640, 400)), ((1201, 1919), (320, 200)),
                                             ((375, 1242), (320, 97)), ((100, 150), (640, 427))])
def test_the_sizes_asked_for(frame: tuple[int, int], size: tuple[int, int]) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (*frame, 3), dtype=np.uint8)
    assert shrink(rgb, size).shape == (size[1], size[0], 3)
    small, mid = work_images(rgb, size)
    assert small.shape == (size[1], size[0], 3)
    assert mid.shape == (2 * size[1], 2 * size[0], 3)


def test_shrinking_averages_a_fine_pattern_away() -> None:
    # a one-pixel checkerboard: any point sampling would keep black or white pixels
    board = np.zeros((1200, 1920, 3), dtype=np.uint8)
    board[0::2, 0::2] = 255
    board[1::2, 1::2] = 255
    for size in ((960, 600), (640, 400), (320, 200)):
        assert np.abs(shrink(board, size).astype(int) - 128).max() <= 1


def test_majority_takes_the_most_frequent_label_and_the_lowest_on_a_tie() -> None:
    labels = np.zeros((9, 9), dtype=np.uint8)
    labels[:, 5:] = 2
    labels[4, 1] = 3  # speckle inside a region of 0
    out = _majority(labels, 4, 5)
    assert out[4, 1] == 0 and out[4, 8] == 2
    rng = np.random.default_rng(1)
    noisy = rng.integers(0, 4, (40, 60)).astype(np.uint8)
    votes = np.stack([np.pad(noisy == c, 2, mode='reflect') for c in range(4)]).astype(int)
    counts = np.stack([sum(np.roll(np.roll(v, dy, 0), dx, 1)
                           for dy in range(-2, 3) for dx in range(-2, 3))[2:-2, 2:-2]
                       for v in votes])
    np.testing.assert_array_equal(_majority(noisy, 4, 5), counts.argmax(axis=0))


@pytest.mark.parametrize(('small', 'size'), [((200, 320), (1920, 1200)), ((97, 320), (1242, 375)),
                                             ((200, 320), (1919, 1201)), ((3, 5), (5, 3)),
                                             ((200, 320, 3), (1920, 1200))])
def test_upscaling_gives_opencvs_nearest_neighbour_pixels(small: tuple[int, ...],
                                                           size: tuple[int, int]) -> None:
    import cv2

    from offemma_segment.pipeline import upscale_nearest

    image = np.random.default_rng(1).integers(0, 256, small, dtype=np.uint8)
    expected = cv2.resize(image, size, interpolation=cv2.INTER_NEAREST)
    assert np.array_equal(upscale_nearest(image, size), expected)
