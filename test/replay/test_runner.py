"""The replay node's bookkeeping of answers (rclpy, no graph) and outcome building."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import numpy as np
import pytest

from offemma_msgs_py import encode_reasoning, rclpy_types, trajectory_to_path
from offemma_planner.evaluation.bags import FrameRef
from offemma_planner.replay.outcome import outcome_of, prediction_of_path
from offemma_planner.replay.replay_node import ReplayNode
from offemma_planner.replay.settings import RunnerConfig

pytestmark = pytest.mark.ros


def record(stamp: float, trajectory: list[list[float]] | None, failure: str | None = None
           ) -> dict:
    return {'stamp': stamp, 'frame_id': 'base_link', 'backend': 'kinematic', 'model': 'm',
            'method': 'cot-sc', 'samples': 2, 'trajectory': trajectory,
            'chains': [{'index': 0, 'text': '', 'actions': None, 'trajectory': trajectory,
                        'failure': failure}],
            'failure': failure, 'timings_ms': {}, 'dt_s': 1.0}


@pytest.fixture
def node():
    replay = ReplayNode(RunnerConfig(path_grace_s=0.2), None)
    try:
        yield replay
    finally:
        replay.close()


def test_answers_are_matched_by_stamp_and_passed_over_frames_found(node: ReplayNode):
    from std_msgs.msg import String

    stamp = 1600000002.1
    node._on_reasoning(String(data=encode_reasoning(record(stamp, [[1.0, 0.0]] * 3))))
    node._on_reasoning(String(data=encode_reasoning(record(stamp + 0.2, None, 'timeout'))))
    node._on_reasoning(String(data='not json'))
    assert node.bad_records == 1
    assert node.passed_over(stamp + 0.1)          # a later frame was answered, not this one
    assert not node.passed_over(stamp)            # answered
    assert not node.passed_over(stamp + 0.3)      # nothing later answered yet
    started = time.monotonic()
    got, path = node.take(stamp + 1e-7, time.monotonic() + 1.0)   # float round-off tolerated
    assert got is not None and got['stamp'] == stamp and path is None
    assert time.monotonic() - started < 1.0       # waited only the Path grace
    missing, _ = node.take(stamp + 0.4, time.monotonic() + 0.1)
    assert missing is None


def test_outcomes_prefer_the_path_and_count_missing_plans():
    ref = FrameRef(index=3, stamp_ns=1_600_000_002_000_000_000, log_ns=0)
    xy = np.array([[1.0, 0.1], [2.0, 0.4], [3.0, 0.9]])
    path = trajectory_to_path(rclpy_types(), xy, ref.stamp, 'base_link', 0.5)
    pred = prediction_of_path(path)
    np.testing.assert_allclose(pred.offsets, [0.5, 1.0, 1.5], atol=1e-9)
    np.testing.assert_allclose(pred.xy, xy)
    with_path = outcome_of(ref, record(ref.stamp, xy.tolist()), path, 0.1, 'timeout')
    np.testing.assert_allclose(with_path.prediction.offsets, [0.5, 1.0, 1.5], atol=1e-9)
    assert with_path.failure is None and len(with_path.chains) == 1
    # no Path came: the record's trajectory at its dt_s
    from_record = outcome_of(ref, record(ref.stamp, xy.tolist()), None, 0.1, 'timeout')
    np.testing.assert_allclose(from_record.prediction.offsets, [1.0, 2.0, 3.0])
    failed = outcome_of(ref, record(ref.stamp, None, 'no_valid_chain: no_list x2'), None, 0.1,
                        'timeout')
    assert failed.prediction is None and failed.failure == 'no_valid_chain: no_list x2'
    nothing = outcome_of(ref, None, None, None, 'timeout')
    assert nothing.failure == 'timeout' and nothing.prediction is None


def _odometry_report(stamp: str, topic: str = '/odometry/filtered') -> object:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    status = DiagnosticStatus(name='planner_node: odometry input', hardware_id=topic,
                              values=[KeyValue(key='newest_stamp', value=stamp)])
    return DiagnosticArray(status=[status])


def test_first_odometry_is_confirmed_by_the_planners_report(node: ReplayNode):
    """confirm_odometry waits for a report of exactly the sample it sent: a report of another
    topic, of no odometry yet, or of a newer run still held by the graph does not count."""
    import threading

    from nav_msgs.msg import Odometry

    stamp_ns = 1_600_000_001_234_567_890
    reports = [_odometry_report('1600000001.235', '/other/odom'), _odometry_report(''),
               _odometry_report('1600000099.000'), _odometry_report('1600000001.235')]

    def planner() -> None:
        for report in reports:
            time.sleep(0.15)
            node._on_diagnostics(report)

    thread = threading.Thread(target=planner)
    started = time.monotonic()
    thread.start()
    assert node.confirm_odometry(Odometry(), stamp_ns, timeout_s=5.0)
    assert time.monotonic() - started >= 0.55    # only the last report confirmed it
    thread.join()
    # A planner that never reports it: False once the timeout has passed.
    node._on_diagnostics(_odometry_report('1600000099.000'))
    started = time.monotonic()
    assert not node.confirm_odometry(Odometry(), stamp_ns, timeout_s=0.3)
    assert time.monotonic() - started >= 0.3


def _segment_report(topic: str, publishers: str | None) -> object:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    values = [KeyValue(key='input_topic', value=topic)]
    if publishers is not None:
        values.append(KeyValue(key='input_publishers', value=publishers))
    return DiagnosticArray(status=[DiagnosticStatus(name='segment_node: VP-Block',
                                                    hardware_id='segment_node',
                                                    values=values)])


@contextlib.contextmanager
def _a_segment_node_publishing_labels(node: ReplayNode) -> Iterator[None]:
    """A publisher of the segment node's labels, matched to the replay's reader: to the
    replay, a segment node runs in the graph."""
    from sensor_msgs.msg import Image

    from offemma_msgs_py import topics

    segment = node.node.create_publisher(Image, topics.SEGMENTATION_LABELS, 1)
    try:
        deadline = time.monotonic() + 10.0
        while not node.segmentation_subs[-1].get_publisher_count():
            assert time.monotonic() < deadline, 'the labels publisher never matched'
            time.sleep(0.05)
        yield
    finally:
        node.node.destroy_publisher(segment)


def test_the_camera_is_confirmed_by_the_segment_nodes_report(node: ReplayNode):
    """With a segment node in the graph (a publisher of its outputs), the first frame waits
    until the node reports our camera writer matched on its side; no segment node, or one
    that does not report the count, is no wait; a node that never reports it is False."""
    from offemma_msgs_py import topics

    camera = node.resolved(topics.CAMERA_IMAGE)
    assert node.confirm_camera_reader(timeout_s=0.0)   # no segment node: at once
    with _a_segment_node_publishing_labels(node):
        started = time.monotonic()
        assert not node.confirm_camera_reader(timeout_s=0.3)   # no report yet
        assert time.monotonic() - started >= 0.3
        node._on_diagnostics(_segment_report('/other/image_raw', '1'))   # not our camera
        node._on_diagnostics(_segment_report(camera, '0'))               # not matched yet
        assert not node.confirm_camera_reader(timeout_s=0.2)
        node._on_diagnostics(_segment_report(camera, '1'))
        assert node.confirm_camera_reader(timeout_s=0.0)
        node._on_diagnostics(_segment_report(camera, None))   # a node without the count
        assert node.confirm_camera_reader(timeout_s=0.0)
        node._on_diagnostics(_segment_report(camera, '0'))
        node._on_diagnostics(_segment_report(camera, 'many'))   # not a count: not waited on
        assert node.confirm_camera_reader(timeout_s=0.0)


def test_a_replay_that_expects_a_segment_node_waits_for_it_before_its_outputs_appear():
    """config.segment_node (the planner's prompt is a segment node's output): the wait holds
    even before the node's outputs have matched here, when discovery is slow for all."""
    from offemma_msgs_py import topics
    from offemma_planner.replay.session import _segment_prompt

    assert [_segment_prompt({'visual_prompt': vp}) for vp in ('overlay', 'mask', 'raw', 'none')] \
        == [topics.SEGMENTATION_OVERLAY, topics.SEGMENTATION_MASK, None, None]
    assert _segment_prompt({}) == topics.SEGMENTATION_OVERLAY   # the params file's default
    replay = ReplayNode(RunnerConfig(segment_node=True), None)
    try:
        assert not replay.confirm_camera_reader(timeout_s=0.2)
        replay._on_diagnostics(_segment_report(replay.resolved(topics.CAMERA_IMAGE), '1'))
        assert replay.confirm_camera_reader(timeout_s=0.0)
    finally:
        replay.close()


def test_waiting_for_the_segment_node_to_pass_a_frame_on(node: ReplayNode):
    """wait_passed_on: at once without a segment node; with one, until the frame's stamp was
    passed on (then forgotten) or answered, else the deadline; a dead graph raises."""
    from offemma_planner.replay.errors import ReplayError
    from offemma_planner.replay.replay_node import _key

    stamp = 1600000002.5
    node.wait_passed_on(stamp, time.monotonic() + 5.0)   # no segment node: no wait
    with _a_segment_node_publishing_labels(node):
        started = time.monotonic()
        node.wait_passed_on(stamp, time.monotonic() + 0.3)
        assert time.monotonic() - started >= 0.3             # not passed on: the deadline
        node.segmented.add(_key(stamp))
        node.wait_passed_on(stamp, time.monotonic() + 5.0)
        assert node.segmented == set()                        # passed on, then forgotten
        node.abort_check = lambda: 'the graph died'
        try:
            with pytest.raises(ReplayError, match='the graph died'):
                node.wait_passed_on(stamp + 1.0, time.monotonic() + 5.0)
        finally:
            node.abort_check = lambda: None


def test_the_replay_takes_the_visual_prompt_image_only_where_it_records_it():
    """A 6.9 MB overlay taken every frame and then dropped (--record-images none or off)
    costs both processes CPU; the labels still tell which frames were passed on."""
    from offemma_msgs_py import topics
    from offemma_planner.replay.session import _segmentation_topics

    labels = topics.SEGMENTATION_LABELS
    assert _segmentation_topics({}, 'jpeg') == (topics.SEGMENTATION_OVERLAY, labels)
    assert _segmentation_topics({'visual_prompt': 'mask'}, 'raw') == \
        (topics.SEGMENTATION_MASK, labels)
    assert _segmentation_topics({'visual_prompt': 'raw'}, 'jpeg') == \
        (topics.SEGMENTATION_OVERLAY, labels)   # a guard's segment node: its overlay is seen
    assert _segmentation_topics({}, 'none') == _segmentation_topics({}, 'off') == (labels,)
