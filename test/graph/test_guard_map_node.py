"""planner_node's traversability memory over real DDS: the OccupancyGrid on
offemma/guard/traversability (odometry frame, guard.yaml's resolution, transient local) and
a plan judged against the memory where the frame itself cannot see.

One graph for the module (--no-segment, visual_prompt raw, kinematic backend, guard.mode
report, so every plan goes out as planned); this process publishes camera, odometry and the
labels a segment node would, of a drive at 2 m/s towards an obstacle fixed in odometry.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import Image
from std_msgs.msg import String

from offemma_msgs_py import decode_reasoning, stamp_to_sec
from offemma_msgs_py.legend import load_legend
from offemma_msgs_py.qos import IMAGE_QOS, MAP_QOS, ODOMETRY_QOS, PLAN_QOS
from offemma_planner.core.camera import ground_under_pixels
from offemma_planner.guard.plan_guard import PlanGuard, load_guard_config

from .conftest import (
    GraphProcess,
    RosProbe,
    image_message,
    make_image,
    odometry_track,
    plan_until_answered,
    planned_record_stamp,
    serve_graph,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = '/offemma_guard_map_test'
CAMERA = '/guard_map_test_camera/image_raw'
ODOM = '/guard_map_test/odom'
GRID = f'{NS}/offemma/guard/traversability'
WIDTH, HEIGHT = 480, 300
SKY, GRASS, OBSTACLE = 1, 2, 7
SPEED = 2.0
START = 194.0                 # odometry starts at x = 0 here, at 2 m/s
FRAMES = (200.0, 201.0, 202.0, 203.0)   # at x = 12, 14, 16, 18
BLOCK_X = (20.0, 21.0)        # the obstacle in odometry, |y| <= 1.5


@pytest.fixture(scope='module')
def graph() -> Iterator[GraphProcess]:
    yield from serve_graph([
        '--no-segment', '--namespace', NS.strip('/'), '--backend', 'kinematic',
        '--set', 'planner_node:visual_prompt=raw', '--set', 'planner_node:input_qos=reliable',
        '--set', 'planner_node:samples=1', '--set', 'planner_node:history.wait_s=1.5',
        '--set', 'planner_node:guard.mode=report',
        '--set', 'planner_node:guard.labels_wait_s=1.0',
        '--set', 'planner_node:guard_map_period_s=0.5',
        '--remap', f'/pylon_camera_node/image_raw:={CAMERA}',
        '--remap', f'/odometry/filtered:={ODOM}',
    ])


def labels_seen_from(x: float, stamp: float) -> Image:
    """What the camera (the RELLIS one scaled to 480x300, guard.yaml's mount) sees from
    odometry (x, 0) heading +x: grass under sky, and the obstacle where it is in view."""
    guard = PlanGuard(load_guard_config(), load_legend())
    bx, by, on_ground = ground_under_pixels(guard.camera_for(np.zeros((HEIGHT, WIDTH),
                                                                      np.uint8)))
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    labels[on_ground & (bx + x >= BLOCK_X[0]) & (bx + x <= BLOCK_X[1])
           & (np.abs(by) <= 1.5)] = OBSTACLE
    return image_message(labels, stamp, 'mono8')


class Drive:
    """The probe's side: odometry of the whole drive, then frames with their labels."""

    def __init__(self, probe: RosProbe) -> None:
        self.probe = probe
        self.camera = probe.publisher(Image, CAMERA, IMAGE_QOS)
        self.labels = probe.publisher(Image, f'{NS}/offemma/segmentation/labels', IMAGE_QOS)
        self.odom = probe.publisher(Odometry, ODOM, ODOMETRY_QOS)
        self.records = probe.collect(String, f'{NS}/offemma/planner/reasoning', PLAN_QOS)
        self.grids = probe.collect(OccupancyGrid, GRID, MAP_QOS)
        probe.wait_matched(self.camera, self.labels, self.odom, self.records, self.grids)
        plan_until_answered(self.camera, self.odom, 50.0, (self.records, planned_record_stamp))
        self.records.clear()
        for msg in odometry_track(START, FRAMES[-1] + 0.3, SPEED, 0.0):
            self.odom.publish(msg)

    def frame(self, stamp: float) -> dict[str, Any]:
        """The labels of the vehicle's pose at stamp, then the camera frame; its record."""
        self.labels.publish(labels_seen_from(SPEED * (stamp - START), stamp))
        time.sleep(0.1)
        self.camera.publish(make_image(stamp, WIDTH, HEIGHT))
        msg = self.records.wait_for(
            lambda m: abs(decode_reasoning(m.data)['stamp'] - stamp) < 1e-6, 20.0,
            f'reasoning record for stamp {stamp}')
        return decode_reasoning(msg.data)


@pytest.fixture(scope='module')
def drive(graph: GraphProcess, probe: RosProbe) -> Drive:
    return Drive(probe)


def test_the_memory_goes_out_as_an_occupancy_grid_and_judges_the_plans(drive: Drive,
                                                                       probe: RosProbe) -> None:
    # x = 12, 14, 16: the obstacle 8, 6 and 4 m ahead, in view; x = 18: 2 m ahead, below it
    records = [drive.frame(stamp) for stamp in FRAMES]
    assert all(r['guard']['labels'] == 'ok' for r in records)
    assert records[0]['guard']['verdict'] == 'unsafe'
    # the last frame's labels hold no obstacle: only the memory knows it is there
    last = records[-1]['guard']
    assert last['verdict'] == 'unsafe' and 'obstacle' in last['fused']['reason']
    assert last['speed_now_mps'] == pytest.approx(SPEED, abs=0.01)
    grid = drive.grids.wait_for(lambda m: stamp_to_sec(m.header.stamp) == FRAMES[-1], 20.0,
                                f'the grid of the frame at {FRAMES[-1]}')
    check_grid(grid, x=SPEED * (FRAMES[-1] - START))
    # one grid every guard_map_period_s of stamps at most: one a frame here, none twice
    stamps = [stamp_to_sec(m.header.stamp) for m in drive.grids.messages]
    assert sorted(set(stamps)) == sorted(stamps)
    # transient local: a reader that joins now still gets the newest grid
    late = probe.collect(OccupancyGrid, GRID, MAP_QOS)
    check_grid(late.wait_for(lambda m: True, 20.0, 'the grid, joining late'),
               x=SPEED * (FRAMES[-1] - START))


def check_grid(grid: OccupancyGrid, *, x: float) -> None:
    """In odom at guard.yaml's resolution, centred on the vehicle at (x, 0), the obstacle's
    cells unsafe, the ground in front free, and most of it unknown."""
    memory = load_guard_config().memory
    assert grid.header.frame_id == 'odom'
    assert grid.info.resolution == pytest.approx(memory.resolution_m)
    cells = round(memory.size_m / memory.resolution_m)
    assert (grid.info.width, grid.info.height) == (cells, cells)
    origin = grid.info.origin.position
    assert origin.x + memory.size_m / 2 == pytest.approx(x, abs=memory.resolution_m)
    assert origin.y + memory.size_m / 2 == pytest.approx(0.0, abs=memory.resolution_m)
    data = np.asarray(grid.data, dtype=np.int8).reshape(cells, cells)
    assert (data != -1).any() and (data == -1).any()
    row = int((0.0 - origin.y) / memory.resolution_m)
    column = int((sum(BLOCK_X) / 2 - origin.x) / memory.resolution_m)
    assert data[row, column] == 100
    free = int((x + 10.0 - origin.x) / memory.resolution_m)   # 10 m ahead: grass
    assert data[row, free] == 0
