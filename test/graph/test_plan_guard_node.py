"""planner_node's plan guard over real DDS: labels paired by stamp, guard.mode, the record,
the chain markers and /diagnostics.

One graph for the module (--no-segment, visual_prompt raw, kinematic backend, guard.mode
stop); this process publishes camera, odometry and the labels a segment node would. Each
frame is judged on its own labels: guard.yaml's memory is off here (test_guard_map_node.py
has it), so the verdicts are the one-frame guard's.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import Image
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from offemma_msgs_py import decode_reasoning, path_to_trajectory
from offemma_msgs_py.config import config_path
from offemma_msgs_py.diagnostics import ERROR, WARN
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, PLAN_QOS
from offemma_planner.core.camera import CameraModel, ground_under_pixels
from offemma_planner.node.chain_markers import UNSAFE_COLOUR

from .conftest import (
    GraphProcess,
    RosProbe,
    diag_status,
    diag_values,
    header_stamp,
    image_message,
    level_of,
    make_image,
    odometry_track,
    plan_until_answered,
    planned_record_stamp,
    serve_graph,
    stamp_of,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = '/offemma_guard_test'
SAMPLES = 3
LABELS_WAIT_S = 1.0
CAMERA = '/guard_test_camera/image_raw'
ODOM = '/guard_test/odom'
GUARD_STATUS = 'planner_node: plan guard'
WIDTH, HEIGHT = 480, 300
SKY, GRASS, OBSTACLE = 1, 2, 7


@pytest.fixture(scope='module')
def graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GraphProcess]:
    settings = yaml.safe_load(config_path('guard.yaml').read_text(encoding='utf-8'))
    settings['memory']['enabled'] = False
    guard_file = tmp_path_factory.mktemp('guard') / 'guard.yaml'
    guard_file.write_text(yaml.safe_dump(settings), encoding='utf-8')
    yield from serve_graph([
        '--no-segment', '--namespace', NS.strip('/'), '--backend', 'kinematic',
        '--set', 'planner_node:visual_prompt=raw',
        '--set', 'planner_node:path_frame=base', '--set', 'planner_node:input_qos=reliable',
        '--set', f'planner_node:samples={SAMPLES}',
        '--set', 'planner_node:history.wait_s=1.5',
        '--set', 'planner_node:guard.mode=stop', '--set', f'planner_node:guard.file={guard_file}',
        '--set', f'planner_node:guard.labels_wait_s={LABELS_WAIT_S}',
        '--set', 'planner_node:diagnostics.period_s=0.25',
        '--remap', f'/pylon_camera_node/image_raw:={CAMERA}',
        '--remap', f'/odometry/filtered:={ODOM}',
    ])


def labels_image(stamp: float, obstacle: bool, encoding: str = 'mono8') -> Image:
    """Grass under sky as the RELLIS camera (scaled to 480x300) sees it, with an obstacle
    block 6-8 m ahead across the path when asked."""
    x, y, on_ground = ground_under_pixels(CameraModel.rellis(WIDTH, HEIGHT))
    labels = np.where(on_ground, GRASS, SKY).astype(np.uint8)
    if obstacle:
        labels[on_ground & (x >= 6.0) & (x <= 8.0) & (np.abs(y) <= 1.5)] = OBSTACLE
    pixels = np.repeat(labels[..., None], 3, axis=2) if encoding == 'rgb8' else labels
    return image_message(pixels, stamp, encoding)


class Io:
    """The probe's publishers and collectors for this graph."""

    def __init__(self, probe: RosProbe) -> None:
        self.probe = probe
        self.camera = probe.publisher(Image, CAMERA, IMAGE_QOS)
        self.labels = probe.publisher(Image, f'{NS}/offemma/segmentation/labels', IMAGE_QOS)
        self.odom = probe.publisher(Odometry, ODOM, ODOMETRY_QOS)
        self.paths = probe.collect(Path, f'{NS}/offemma/planner/path', PLAN_QOS)
        self.chains = probe.collect(MarkerArray, f'{NS}/offemma/planner/chains', PLAN_QOS)
        self.records = probe.collect(String, f'{NS}/offemma/planner/reasoning', PLAN_QOS)
        self.diagnostics = probe.collect(DiagnosticArray, '/diagnostics', 10)
        probe.wait_matched(self.camera, self.labels, self.odom, self.paths, self.chains,
                           self.records, self.diagnostics)
        plan_until_answered(self.camera, self.odom, 50.0, (self.records, planned_record_stamp),
                            (self.paths, header_stamp))
        for collector in (self.paths, self.chains, self.records, self.diagnostics):
            collector.clear()

    def frame(self, stamp: float, labels: Image | None) -> dict[str, Any]:
        """Odometry up to just past stamp (2 m/s straight), the labels, then the camera
        frame; the frame's reasoning record."""
        for msg in odometry_track(stamp - 6.0, stamp + 0.3, 2.0, 0.0):
            self.odom.publish(msg)
        self.diagnostics.clear()
        if labels is not None:
            self.labels.publish(labels)
            time.sleep(0.1)
        self.camera.publish(make_image(stamp, WIDTH, HEIGHT))
        return self.record_for(stamp)

    def record_for(self, stamp: float) -> dict[str, Any]:
        msg = self.records.wait_for(
            lambda m: abs(decode_reasoning(m.data)['stamp'] - stamp) < 1e-6, 20.0,
            f'reasoning record for stamp {stamp}')
        return decode_reasoning(msg.data)

    def path_for(self, stamp: float) -> np.ndarray:
        msg = self.paths.wait_for(lambda m: abs(header_stamp(m) - stamp) < 1e-6, 20.0, 'path')
        return path_to_trajectory(msg)

    def guard_status(self, level: int, needle: str) -> Any:
        """The first plan guard status at this level whose message holds needle."""
        array = self.diagnostics.wait_for(
            lambda a: (s := diag_status(a, GUARD_STATUS)) is not None and level_of(s) == level
            and needle in s.message, 20.0, f'plan guard status {level} with {needle!r}')
        return diag_status(array, GUARD_STATUS)

    def set_mode(self, mode: str) -> None:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        answer = self.probe.call(SetParameters, f'{NS}/planner_node/set_parameters',
                                 SetParameters.Request(parameters=[
                                     Parameter('guard.mode', value=mode).to_parameter_msg()]))
        assert answer.results[0].successful


@pytest.fixture(scope='module')
def io(graph: GraphProcess, probe: RosProbe) -> Io:
    return Io(probe)


def test_an_unsafe_path_becomes_the_stop_plan_with_an_error_diagnostic(io: Io) -> None:
    stamp = 100.0
    record = io.frame(stamp, labels_image(stamp, obstacle=True))
    guard = record['guard']
    assert guard['mode'] == 'stop' and guard['labels'] == 'ok'
    assert guard['verdict'] == 'unsafe' and guard['action'] == 'stop'
    assert guard['fused']['first_unsafe_step'] == 3      # 2 m/s: the front reaches 6 m in step 3
    assert all(c['verdict'] == 'unsafe' for c in guard['chains'])
    assert record['failure'] is None
    np.testing.assert_array_equal(io.path_for(stamp), np.zeros((5, 2)))
    markers = io.chains.wait_for(
        lambda m: m.markers and stamp_of(m.markers[-1]) == (100, 0), what='chains')
    strips = [m for m in markers.markers if m.action == Marker.ADD]
    assert len(strips) == SAMPLES
    assert all((m.color.r, m.color.g, m.color.b) == UNSAFE_COLOUR for m in strips)
    values = diag_values(io.guard_status(ERROR, 'stop plan published: obstacle'))
    assert int(values['frames_stopped']) >= 1 and int(values['frames_unsafe']) >= 1


def test_clear_labels_leave_the_models_path(io: Io) -> None:
    stamp = 110.0
    record = io.frame(stamp, labels_image(stamp, obstacle=False))
    assert record['guard']['verdict'] == 'ok' and record['guard']['action'] == 'none'
    assert io.path_for(stamp)[-1] == pytest.approx([10.0, 0.0], abs=0.05)


def test_report_and_chains_modes(io: Io) -> None:
    io.set_mode('report')
    try:
        stamp = 120.0
        record = io.frame(stamp, labels_image(stamp, obstacle=True))
        assert record['guard']['verdict'] == 'unsafe' and record['guard']['action'] == 'none'
        assert io.path_for(stamp)[-1] == pytest.approx([10.0, 0.0], abs=0.05)
        io.set_mode('chains')
        stamp = 130.0
        record = io.frame(stamp, labels_image(stamp, obstacle=True))
        # the kinematic backend's chains are all the same answer: none is left
        assert record['guard']['dropped_chains'] == list(range(SAMPLES))
        assert record['guard']['action'] == 'stop'
        assert not any(chain['kept'] for chain in record['chains'])
        np.testing.assert_array_equal(io.path_for(stamp), np.zeros((5, 2)))
    finally:
        io.set_mode('stop')


def test_missing_or_late_labels_are_unseen_never_ok(io: Io) -> None:
    stamp = 140.0
    record = io.frame(stamp, None)
    assert record['guard']['labels'] == 'missing'
    assert record['guard']['verdict'] == 'unseen' and record['guard']['action'] == 'none'
    assert io.path_for(stamp)[-1] == pytest.approx([10.0, 0.0], abs=0.05)
    io.guard_status(WARN, 'labels missing')
    # labels of the right stamp, but only after the frame has waited its labels_wait_s
    stamp = 150.0
    for msg in odometry_track(stamp - 6.0, stamp + 0.3, 2.0, 0.0):
        io.odom.publish(msg)
    io.camera.publish(make_image(stamp, WIDTH, HEIGHT))
    time.sleep(LABELS_WAIT_S + 1.0)
    io.labels.publish(labels_image(stamp, obstacle=True))
    record = io.record_for(stamp)
    assert record['guard']['verdict'] == 'unseen'
    # and another frame's labels are never taken for this one
    stamp = 160.0
    record = io.frame(stamp, labels_image(stamp - 0.5, obstacle=True))
    assert record['guard']['labels'] == 'missing' and record['guard']['verdict'] == 'unseen'


def test_a_broken_labels_image_is_a_diagnostic_and_the_frame_keeps_its_record(io: Io) -> None:
    stamp = 170.0
    record = io.frame(stamp, labels_image(stamp, obstacle=True, encoding='rgb8'))
    guard = record['guard']
    assert guard['labels'] == 'bad' and 'rgb8' in guard['labels_error']
    assert guard['verdict'] == 'unseen'
    assert record['trajectory'] is not None
    values = diag_values(io.guard_status(WARN, 'labels bad'))
    assert 'rgb8' in values['last_labels_error']
