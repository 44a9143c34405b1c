"""Images as CDR bytes: what rclpy writes and reads, without rclpy's copies.

rclpy leaves CDR's alignment padding uninitialised, so bytes are compared through rclpy's own
deserialiser (and by length), not byte for byte.
"""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image

from offemma_msgs_py import (
    ImageConversionError,
    image_to_numpy,
    make_header,
    numpy_to_image,
    rclpy_types,
)
from offemma_msgs_py.image import bad_frame_image, bad_frame_reason
from offemma_msgs_py.image_wire import (
    WireImage,
    decode_image,
    encode_bad_frame,
    encode_image,
    encode_image_message,
)

TYPES = rclpy_types()


def _pixels(shape, dtype=np.uint8, seed=0):
    return np.random.default_rng(seed).integers(0, np.iinfo(dtype).max, shape, dtype=dtype)


# frame ids of every length modulo 4 move the fields after them across CDR alignments
@pytest.mark.parametrize('frame_id', ['', 'c', 'cam', 'camera', 'pylon_camera_link'])
@pytest.mark.parametrize(('shape', 'encoding', 'dtype'), [
    ((5, 7, 3), 'rgb8', np.uint8),
    ((5, 7), 'mono8', np.uint8),
    ((3, 5), 'mono16', np.uint16),
    ((4, 3, 4), 'bgra8', np.uint8),
])
def test_encoded_bytes_are_what_rclpy_writes(frame_id, shape, encoding, dtype):
    pixels = _pixels(shape, dtype)
    header = make_header(TYPES, 1600000002.25, frame_id)
    message = numpy_to_image(TYPES, pixels, encoding, header)
    for raw in (encode_image(pixels, encoding, header), encode_image_message(message)):
        _assert_same_cdr(raw, message)


def _assert_same_cdr(raw, message):
    assert len(raw) == len(serialize_message(message))
    assert deserialize_message(raw, Image) == message


def test_decoded_image_has_the_fields_and_pixels_and_an_rclpy_header():
    pixels = _pixels((6, 9, 3))
    header = make_header(TYPES, 12.5, 'cam')
    wire = decode_image(serialize_message(numpy_to_image(TYPES, pixels, 'rgb8', header)),
                        TYPES)
    assert isinstance(wire, WireImage)
    assert isinstance(wire.header, TYPES.Header)
    assert (wire.header.stamp.sec, wire.header.stamp.nanosec) == (12, 500_000_000)
    assert wire.header.frame_id == 'cam'
    assert (wire.height, wire.width, wire.encoding, wire.step) == (6, 9, 'rgb8', 27)
    np.testing.assert_array_equal(image_to_numpy(wire), pixels)


def test_rclpy_reads_the_encoded_bytes_as_an_ordinary_image():
    pixels = _pixels((4, 6))
    raw = encode_image(pixels, 'mono8', make_header(TYPES, 3.0, 'cam'))
    msg = deserialize_message(raw, Image)
    assert (msg.height, msg.width, msg.encoding, msg.header.frame_id) == (4, 6, 'mono8', 'cam')
    np.testing.assert_array_equal(image_to_numpy(msg), pixels)


def test_row_padding_survives_the_round_trip():
    pixels = _pixels((3, 4, 3))
    padded = np.zeros((3, 16), dtype=np.uint8)
    padded[:, :12] = pixels.reshape(3, 12)
    msg = TYPES.Image(header=make_header(TYPES, 0.0, 'cam'), height=3, width=4,
                      encoding='rgb8', is_bigendian=0, step=16, data=padded.tobytes())
    raw = encode_image_message(msg)
    _assert_same_cdr(raw, msg)
    np.testing.assert_array_equal(image_to_numpy(decode_image(raw, TYPES)), pixels)


def test_a_bad_frame_keeps_its_reason_and_stamp():
    header = make_header(TYPES, 7.0, 'cam')
    raw = encode_bad_frame(header, 'segment_node: bad camera frame: empty')
    _assert_same_cdr(raw, bad_frame_image(TYPES, header, 'segment_node: bad camera frame: empty'))
    wire = decode_image(raw, TYPES)
    assert bad_frame_reason(wire) == 'segment_node: bad camera frame: empty'
    assert wire.header.stamp.sec == 7
    with pytest.raises(ImageConversionError, match='bad camera frame'):
        image_to_numpy(wire)


@pytest.mark.parametrize('raw', [b'', b'\x00\x01\x00\x00', b'garbage' * 3])
def test_bytes_that_are_no_image_are_a_conversion_error(raw):
    with pytest.raises(ImageConversionError, match='not a serialised sensor_msgs/Image'):
        decode_image(raw, TYPES)


def test_truncated_bytes_are_a_conversion_error():
    raw = encode_image(_pixels((8, 8, 3)), 'rgb8', make_header(TYPES, 0.0, 'cam'))
    with pytest.raises(ImageConversionError):
        image_to_numpy(decode_image(raw[:100], TYPES))


def test_wrong_shape_for_the_encoding_is_refused():
    with pytest.raises(ImageConversionError, match='does not fit encoding'):
        encode_image(_pixels((4, 4)), 'rgb8', make_header(TYPES, 0.0, 'cam'))
