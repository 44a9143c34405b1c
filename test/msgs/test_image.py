"""Image <-> numpy on rclpy messages and rosbags dataclasses, good and broken."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from offemma_msgs_py import (
    ImageConversionError,
    compressed_to_rgb,
    image_to_numpy,
    image_to_rgb,
    make_header,
    numpy_to_image,
    rclpy_types,
    rgb_to_compressed,
)


def _rgb(height=6, width=7, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def test_rgb8_round_trip(types):
    rgb = _rgb()
    msg = numpy_to_image(types, rgb, 'rgb8', make_header(types, 1.5, 'cam'))
    assert (msg.height, msg.width, msg.step) == (6, 7, 21)
    np.testing.assert_array_equal(image_to_rgb(msg), rgb)


def test_bgr8_is_swapped_to_rgb(types):
    rgb = _rgb()
    msg = numpy_to_image(types, rgb[:, :, ::-1], 'bgr8', make_header(types, 0.0, 'cam'))
    np.testing.assert_array_equal(image_to_rgb(msg), rgb)


def test_mono8_becomes_grey_rgb(types):
    grey = _rgb()[:, :, 0]
    msg = numpy_to_image(types, grey, 'mono8', make_header(types, 0.0, 'cam'))
    out = image_to_rgb(msg)
    assert out.shape == (6, 7, 3)
    for channel in range(3):
        np.testing.assert_array_equal(out[:, :, channel], grey)


def test_step_padding_is_honoured(types):
    rgb = _rgb(4, 5)
    padded = np.zeros((4, 5 * 3 + 9), dtype=np.uint8)
    padded[:, :15] = rgb.reshape(4, 15)
    padded[:, 15:] = 77
    msg = types.Image(header=make_header(types, 0.0, 'cam'), height=4, width=5,
                      encoding='rgb8', is_bigendian=0, step=24,
                      data=np.frombuffer(padded.tobytes(), np.uint8) if types.from_typestore
                      else padded.tobytes())
    np.testing.assert_array_equal(image_to_rgb(msg), rgb)


def test_big_endian_mono16(types):
    values = np.array([[0x0102, 0xFF00], [0x8000, 0x00FF]], dtype='>u2')
    data = values.tobytes()
    msg = types.Image(header=make_header(types, 0.0, 'cam'), height=2, width=2,
                      encoding='mono16', is_bigendian=1, step=4,
                      data=np.frombuffer(data, np.uint8) if types.from_typestore else data)
    pixels = image_to_numpy(msg)
    np.testing.assert_array_equal(pixels, values.astype('<u2'))
    assert image_to_rgb(msg)[0, 1, 0] == 0xFF


@pytest.mark.parametrize(('pattern', 'offsets'), [
    ('rggb', {'r': (0, 0), 'b': (1, 1)}),
    ('bggr', {'r': (1, 1), 'b': (0, 0)}),
    ('gbrg', {'r': (1, 0), 'b': (0, 1)}),
    ('grbg', {'r': (0, 1), 'b': (1, 0)}),
])
def test_bayer_patterns_demosaic_to_the_right_colour(types, pattern, offsets):
    """A flat orange scene mosaicked with each ROS pattern must come back orange."""
    colour = {'r': 220, 'g': 120, 'b': 20}
    mosaic = np.full((16, 16), colour['g'], dtype=np.uint8)
    for channel in ('r', 'b'):
        row, col = offsets[channel]
        mosaic[row::2, col::2] = colour[channel]
    msg = numpy_to_image(types, mosaic, f'bayer_{pattern}8', make_header(types, 0.0, 'cam'))
    centre = image_to_rgb(msg)[4:12, 4:12].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(centre, [220, 120, 20], atol=3)


@pytest.mark.parametrize(('change', 'message'), [
    ({'encoding': 'yuv422_weird'}, 'unsupported image encoding'),
    ({'height': 0}, 'zero size'),
    ({'step': 3}, 'shorter than a row'),
    ({'data': b'\x00' * 10}, 'truncated'),
])
def test_broken_images_raise_clear_errors(types, change, message):
    fields = {'header': make_header(types, 0.0, 'cam'), 'height': 6, 'width': 7,
              'encoding': 'rgb8', 'is_bigendian': 0, 'step': 21, 'data': bytes(6 * 21)}
    fields.update(change)
    if types.from_typestore:
        fields['data'] = np.frombuffer(fields['data'], np.uint8)
    with pytest.raises(ImageConversionError, match=message):
        image_to_rgb(types.Image(**fields))


@pytest.mark.parametrize('fmt', ['jpeg', 'png'])
def test_compressed_round_trip(types, fmt):
    rgb = np.zeros((32, 48, 3), dtype=np.uint8)
    rgb[:, :24] = (200, 30, 30)
    rgb[:, 24:] = (30, 30, 200)
    msg = rgb_to_compressed(types, rgb, make_header(types, 2.0, 'cam'), fmt=fmt)
    out = compressed_to_rgb(msg)
    assert out.shape == rgb.shape
    tolerance = 12 if fmt == 'jpeg' else 0
    assert np.abs(out[8:24, 4:20].astype(int) - [200, 30, 30]).max() <= tolerance
    assert np.abs(out[8:24, 28:44].astype(int) - [30, 30, 200]).max() <= tolerance


def test_broken_jpeg_raises(types):
    good = rgb_to_compressed(types, _rgb(32, 32), make_header(types, 0.0, 'cam'))
    truncated = bytes(memoryview(good.data).cast('B'))[:20]
    msg = types.CompressedImage(header=good.header, format='jpeg',
                                data=np.frombuffer(truncated, np.uint8) if types.from_typestore
                                else truncated)
    with pytest.raises(ImageConversionError, match='does not decode'):
        compressed_to_rgb(msg)
    empty = types.CompressedImage(header=good.header, format='jpeg',
                                  data=np.zeros(0, np.uint8) if types.from_typestore else b'')
    with pytest.raises(ImageConversionError, match='no data'):
        compressed_to_rgb(empty)


def test_full_resolution_rgb8_converts_fast_enough_to_matter():
    """A 1920x1200 frame converts without per-pixel Python work (a correctness check of size)."""
    types = rclpy_types()
    rgb = np.ascontiguousarray(cv2.resize(_rgb(12, 19), (1920, 1200)))
    msg = numpy_to_image(types, rgb, 'rgb8', make_header(types, 0.0, 'cam'))
    assert len(msg.data) == 1920 * 1200 * 3
    np.testing.assert_array_equal(image_to_rgb(msg), rgb)


def test_use_opencv_threads_sets_the_count_and_zero_gives_back_the_default() -> None:
    """1 keeps OpenCV on the calling thread; 0 returns to its own default (one per core);
    a negative count is refused rather than passed on (cv2 reads it as the default)."""
    import cv2

    from offemma_msgs_py.image import use_opencv_threads

    before = cv2.getNumThreads()
    try:
        assert use_opencv_threads(1) == 1 == cv2.getNumThreads()
        cv2.setNumThreads(-1)
        default = cv2.getNumThreads()
        use_opencv_threads(1)
        assert use_opencv_threads(0) == default == cv2.getNumThreads()
        with pytest.raises(ValueError, match='>= 0'):
            use_opencv_threads(-1)
    finally:
        cv2.setNumThreads(before)
