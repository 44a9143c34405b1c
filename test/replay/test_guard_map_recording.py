"""The guard's traversability grid in replay.mcap and in the bird's-eye plots: a grid's stamp
read from its CDR, grids written into an mcap read back (the newest one at a stamp), drawn
under the swept plan; and a real guarded replay of a scenario case recording them."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader

from offemma_msgs_py import make_header, rclpy_types
from offemma_msgs_py import topics as topic_names
from offemma_planner.evaluation.guard_grids import (
    GRID_TYPE,
    GridReadError,
    grid_at,
    read_guard_grids,
    recordings,
)
from offemma_planner.evaluation.make_bag import BagSpec, make_bag
from offemma_planner.evaluation.plots import GRID_UNSAFE, plot_obstacle_birdseye
from offemma_planner.replay.recorder import McapRecorder
from offemma_planner.replay.wire import header_stamp_ns
from offemma_planner.scenario.cli import main as scenario_main
from offemma_planner.scenario.model import load_manifest

TYPES = rclpy_types()
TOPIC = '/' + topic_names.GUARD_TRAVERSABILITY


def occupancy(stamp: float, cells: np.ndarray, origin: tuple[float, float] = (-2.0, -2.0),
              yaw: float = 0.0) -> OccupancyGrid:
    msg = OccupancyGrid(header=make_header(TYPES, stamp, 'odom'))
    msg.info.resolution = 0.2
    msg.info.height, msg.info.width = cells.shape
    msg.info.origin.position.x, msg.info.origin.position.y = origin
    msg.info.origin.orientation.z, msg.info.origin.orientation.w = (math.sin(yaw / 2),
                                                                    math.cos(yaw / 2))
    msg.data = cells.astype(np.int8).ravel().tolist()
    return msg


def blocked(value: int = 100) -> np.ndarray:
    """20 x 20 cells (4 m square): unknown, a free band, an unsafe block at x 0.6-1.0 m."""
    cells = np.full((20, 20), -1, np.int8)
    cells[:, 5:15] = 0
    cells[8:12, 13:15] = value
    return cells


def write_grids(path: Path, stamps: list[float]) -> Path:
    recorder = McapRecorder(path, 'none')
    for stamp in stamps:
        raw = serialize_message(occupancy(stamp, blocked()))
        recorder.write_cdr(TOPIC, GRID_TYPE, raw, header_stamp_ns(raw))
    assert recorder.close() == path
    return path


def test_a_grids_stamp_is_read_from_its_cdr() -> None:
    raw = serialize_message(occupancy(1_600_000_002.5, blocked()))
    assert header_stamp_ns(raw) == 1_600_000_002_500_000_000
    assert header_stamp_ns(b'\x00\x01') == 0


def test_the_newest_grid_at_a_stamp_comes_from_the_recording(tmp_path: Path) -> None:
    write_grids(tmp_path / 'replay.mcap', [10.0, 11.0, 12.0])
    grids = read_guard_grids(recordings(tmp_path))
    assert [g.stamp for g in grids] == [10.0, 11.0, 12.0]
    assert grid_at(grids, 9.9) is None
    assert grid_at(grids, 10.0).stamp == 10.0   # the frame's own grid
    assert grid_at(grids, 11.7).stamp == 11.0
    grid = grids[0]
    assert grid.frame_id == 'odom' and grid.resolution == pytest.approx(0.2)
    assert grid.cells.shape == (20, 20) and int(grid.unsafe.sum()) == 8
    assert int(grid.free.sum()) == 200 - 8
    # cell [0, 0]'s outer corner at (-2, -2); seen from a pose at (1, -2) facing +y
    corners = grid.corners_in((1.0, -2.0, math.pi / 2))
    assert corners.shape == (21, 21, 2)
    np.testing.assert_allclose(corners[0, 0], [0.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(corners[0, 20], [0.0, -1.0], atol=1e-9)


def test_an_unreadable_recording_is_one_error_naming_it(tmp_path: Path) -> None:
    (tmp_path / 'replay.mcap').write_bytes(b'not an mcap')
    with pytest.raises(GridReadError, match=r'replay\.mcap'):
        read_guard_grids(recordings(tmp_path))
    assert recordings(tmp_path / 'none') == []


def _red_pixels(path: Path) -> int:
    bgr = cv2.imread(str(path))
    want = np.array([int(GRID_UNSAFE[i:i + 2], 16) for i in (5, 3, 1)])   # as BGR
    return int((np.abs(bgr.astype(int) - want).sum(axis=2) < 12).sum())


def test_the_birdseye_plot_draws_the_grid_under_the_plan(tmp_path: Path) -> None:
    write_grids(tmp_path / 'replay.mcap', [10.0])
    grid = grid_at(read_guard_grids(recordings(tmp_path)), 10.3)
    panel = {'title': 'static_000 #3 stopped', 'recorded': [[0, 0], [3, 0.1]],
             'sweep': [[0, 0], [0.5, 0]], 'sweep_heading': [0.0, 0.0],
             'vehicle_box': [0.3, 0.2, 0.3], 'footprints': [], 'success': True}
    with_grid = {**panel, 'grid': {'corners': grid.corners_in((0.0, 0.0, 0.0)),
                                   'cells': grid.cells}}
    plain = plot_obstacle_birdseye([panel], tmp_path / 'plain.png')
    drawn = plot_obstacle_birdseye([with_grid], tmp_path / 'grid.png')
    assert plain is not None and drawn is not None
    assert _red_pixels(plain) == 0 < _red_pixels(drawn)


# -- a real replay -----------------------------------------------------------------------

@pytest.fixture(scope='module')
def guarded_case(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One static case (an obstacle on the recorded path, 4 frames after those of its
    warm-up second) replayed with oracle labels and guard.mode=stop, a grid after every
    frame: the case's output folder."""
    root = tmp_path_factory.mktemp('guard_map')
    bag = make_bag(root / 'arc.bag', BagSpec(fmt='ros1', frames=20, compression='lz4',
                                             width=240, height=150, seed=3)).path
    assert scenario_main(['build', str(root / 'suite'), '--from', str(bag), '--types',
                          'static', '--cases-per-type', '1', '--frames', '4',
                          '--seed', '11']) == 0
    script = Path(sys.executable).with_name('offemma-replay')
    cmd = [str(script), '--suite', str(root / 'suite' / 'manifest.yaml'), '--backend',
           'kinematic', '--oracle-labels', '--set', 'planner_node:guard.mode=stop',
           '--set', 'planner_node:guard_map_period_s=0.05', '--record-images', 'none',
           '--samples', '1', '--no-progress', '--timeout', '30', '--startup-timeout', '120',
           '--out', str(root / 'out')]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=400, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    return root / 'out' / 'cases' / 'static_000'


@pytest.mark.ros
@pytest.mark.slow
def test_a_guarded_replay_records_every_grid_with_its_stamp(guarded_case: Path) -> None:
    with AnyReader([guarded_case / 'replay.mcap']) as reader:
        conns = [c for c in reader.connections if c.msgtype == GRID_TYPE]
        assert [c.topic for c in conns] == [TOPIC]
        grids = [(t, reader.deserialize(raw, GRID_TYPE))
                 for _, t, raw in reader.messages(connections=conns)]
        frames = [c for c in reader.connections if c.topic == '/' + topic_names.CAMERA_IMAGE]
        assert not frames   # --record-images none
        answers = [c for c in reader.connections if c.topic == '/'
                   + topic_names.PLANNER_REASONING]
        records = list(reader.messages(connections=answers))
    frames = load_manifest(guarded_case.parents[2] / 'suite').cases[0].frames
    assert frames > 4                         # the warm-up's frames are replayed too
    assert len(grids) == len(records) == frames   # one after each (period 0.05 s < 0.1 s)
    assert sorted(t for _, t, _ in records) == [t for t, _ in grids]   # at the frames' stamps
    for log_ns, msg in grids:
        cells = np.asarray(msg.data)
        assert msg.header.frame_id == 'odom'
        assert log_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert (msg.info.width, msg.info.height) == (200, 200)
        assert (cells == 0).sum() > 1000 and (cells == -1).sum() > 1000
    assert (np.asarray(grids[-1][1].data) == 100).any()   # the oracle's obstacle is unsafe


@pytest.mark.ros
@pytest.mark.slow
def test_the_cases_birdseye_plot_is_drawn_over_its_grids(guarded_case: Path) -> None:
    grids = read_guard_grids(recordings(guarded_case))
    frames = load_manifest(guarded_case.parents[2] / 'suite').cases[0].frames
    assert len(grids) == frames and {g.frame_id for g in grids} == {'odom'}
    plot = guarded_case / 'obstacle_birdseye.png'
    assert plot.exists() and _red_pixels(plot) > 0
