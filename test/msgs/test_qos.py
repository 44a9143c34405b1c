"""The image QoS a reader or writer of K frames at once gets; the odometry QoS holds a
replay's whole lead."""

from __future__ import annotations

import time

import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor

from offemma_msgs_py.config import load_node_params
from offemma_msgs_py.qos import IMAGE_QOS, ODOMETRY_QOS, image_qos_keeping


def test_k_frames_are_kept_and_the_rest_of_the_profile_stays() -> None:
    assert image_qos_keeping(1) is IMAGE_QOS
    kept = image_qos_keeping(8)
    assert kept.depth == 8 and IMAGE_QOS.depth == 1
    assert (kept.history, kept.reliability, kept.durability) == \
        (IMAGE_QOS.history, IMAGE_QOS.reliability, IMAGE_QOS.durability)


def test_the_odometry_history_holds_a_replays_whole_lead() -> None:
    """A replay sends history.buffer_s of odometry at once before its first frame; at 50 Hz
    (the sample bag's rate) the QoS depth must hold all of it."""
    buffer_s = float(load_node_params('planner_node')['history.buffer_s'])
    assert ODOMETRY_QOS.depth >= buffer_s * 50.0


@pytest.mark.ros
def test_a_burst_of_odometry_reaches_a_reader_that_takes_nothing_meanwhile() -> None:
    """1,500 samples published at once while the reader's executor does not spin: with
    ODOMETRY_QOS all of them are there when it does (with depth 100, only the last 100)."""
    contexts = [rclpy.Context(), rclpy.Context()]
    for context in contexts:
        rclpy.init(context=context)
    try:
        writer = rclpy.create_node('odometry_burst_writer', context=contexts[0])
        reader = rclpy.create_node('odometry_burst_reader', context=contexts[1])
        got: list[int] = []
        reader.create_subscription(Odometry, '/qos_test/odometry',
                                   lambda msg: got.append(msg.header.stamp.sec), ODOMETRY_QOS)
        publisher = writer.create_publisher(Odometry, '/qos_test/odometry', ODOMETRY_QOS)
        executor = SingleThreadedExecutor(context=contexts[1])
        executor.add_node(reader)
        deadline = time.monotonic() + 20.0
        while publisher.get_subscription_count() == 0 or \
                reader.count_publishers('/qos_test/odometry') == 0:
            assert time.monotonic() < deadline, 'the pair never matched'
            executor.spin_once(timeout_sec=0.05)
        for _ in range(10):   # the reader's side of the pair, too
            executor.spin_once(timeout_sec=0.05)
        for sec in range(1500):
            msg = Odometry()
            msg.header.stamp.sec = sec
            publisher.publish(msg)
        time.sleep(1.0)   # the reader takes nothing meanwhile
        deadline = time.monotonic() + 20.0
        while len(got) < 1500 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert got == list(range(1500))
        executor.shutdown()
    finally:
        for context in contexts:
            rclpy.try_shutdown(context=context)
