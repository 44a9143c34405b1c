"""replay.mcap's images: JPEGs scaled to the configured width, label ids and WireImages exact."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from offemma_msgs_py import image_to_numpy, make_header, rclpy_types
from offemma_msgs_py.image_wire import wire_pixels
from offemma_planner.replay import cli
from offemma_planner.replay.recorder import McapRecorder

TYPES = rclpy_types()


def _record(path: Path, jpeg_width: int) -> dict[str, object]:
    rng = np.random.default_rng(0)
    camera = wire_pixels(rng.integers(0, 256, (120, 192, 3), dtype=np.uint8), 'rgb8',
                         make_header(TYPES, 1.0, 'cam'))
    labels = wire_pixels(rng.integers(0, 20, (120, 192), dtype=np.uint8), 'mono8',
                         make_header(TYPES, 1.0, 'cam'))
    recorder = McapRecorder(path, 'jpeg', jpeg_width)
    recorder.write('/camera', camera, 1)
    recorder.write('/labels', labels, 1)
    assert recorder.close() == path
    with AnyReader([path]) as reader:
        messages = {conn.topic: reader.deserialize(raw, conn.msgtype)
                    for conn, _, raw in reader.messages()}
    messages['labels_sent'] = labels
    return messages


@pytest.mark.parametrize(('jpeg_width', 'size'), [(96, (96, 60)), (0, (192, 120)),
                                                  (500, (192, 120))])
def test_a_colour_image_is_a_jpeg_at_most_the_configured_width(tmp_path, jpeg_width, size):
    messages = _record(tmp_path / 'replay.mcap', jpeg_width)
    jpeg = cv2.imdecode(np.asarray(messages['/camera/compressed'].data), cv2.IMREAD_COLOR)
    assert (jpeg.shape[1], jpeg.shape[0]) == size


def test_label_ids_stay_raw_and_exact_at_their_own_size(tmp_path):
    messages = _record(tmp_path / 'replay.mcap', 96)
    np.testing.assert_array_equal(image_to_numpy(messages['/labels']),
                                  image_to_numpy(messages['labels_sent']))


def test_a_negative_width_is_refused(tmp_path):
    with pytest.raises(ValueError, match='must be >= 0'):
        McapRecorder(tmp_path / 'replay.mcap', 'jpeg', -1)


@pytest.mark.parametrize('width', ['-1', '9.5'])
def test_the_cli_refuses_a_width_that_is_no_pixel_count(small_ros1_bag, tmp_path, capsys,
                                                        width):
    out = tmp_path / 'out'
    if width == '9.5':   # argparse's own type check: exit 2 with its usage line
        with pytest.raises(SystemExit) as stop:
            cli.main([str(small_ros1_bag), '--out', str(out), '--record-jpeg-width', width])
        assert stop.value.code == 2
    else:
        assert cli.main([str(small_ros1_bag), '--out', str(out), '--no-progress',
                         '--record-jpeg-width', width]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and '--record-jpeg-width' in err
    assert not out.exists()
