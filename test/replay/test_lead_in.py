"""The lockstep loop's start: the first frame's odometry goes out while its pixels are still
being read, frames read ahead before the loop are handed to it and closed by it, and every
frame still follows its own odometry (a recording node, no ROS graph)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from offemma_msgs_py.stamps import stamp_to_ns
from offemma_planner.evaluation.bags import index_bags
from offemma_planner.replay.pacing import read_ahead, run_frames
from offemma_planner.replay.settings import RunnerConfig
from offemma_planner.replay.wire import warm_up


class RecordingNode:
    """What FrameFeeder and run_lockstep call on a ReplayNode, written down in order."""

    def __init__(self) -> None:
        self.events: list[tuple[str, int]] = []

    def publish_clock(self, stamp_sec: float) -> None:
        self.events.append(('clock', round(stamp_sec * 1e9)))

    def publish_odometry(self, msgs: Any, stamps_ns: Any, paced: bool = True) -> None:
        self.events.extend(('odom', int(ns)) for ns in stamps_ns)

    def confirm_odometry(self, msg: Any, stamp_ns: int, timeout_s: float) -> bool:
        self.events.append(('odom', int(stamp_ns)))
        return True

    def publish_frame(self, image: Any, info: Any, oracle: Any = None) -> None:
        self.events.append(('frame', stamp_to_ns(image.header.stamp)))

    def take(self, stamp: float, deadline: float) -> tuple[None, None]:
        return None, None   # every frame times out: the order of what was sent is the test

    def resolved(self, topic: str) -> str:
        return topic


class NotedReading:
    """read_ahead's iterator, noting in the node's events when the loop first asks it."""

    def __init__(self, reading: Any, events: list[tuple[str, int]]) -> None:
        self.reading, self.events, self.closed = reading, events, False

    def __iter__(self) -> NotedReading:
        return self

    def __next__(self) -> Any:
        ref, msg = next(self.reading)
        self.events.append(('read', ref.stamp_ns))
        return ref, msg

    def close(self) -> None:
        self.closed = True
        self.reading.close()


def test_the_first_frames_odometry_goes_out_before_its_pixels_are_awaited(
        small_ros1_bag: Path) -> None:
    index = index_bags([small_ros1_bag])
    config = RunnerConfig(odometry_lead_s=0.5, lookahead_s=0.1, timeout_s=0.0)
    node = RecordingNode()
    frames = index.frames[1:]
    reading = NotedReading(read_ahead(index, frames, depth=4), node.events)
    outcomes: list[Any] = []
    run_frames(node, index, index.frames, done={index.frames[0].index}, config=config,
               on_outcome=outcomes.append, reading=reading)

    assert [o.ref.index for o in outcomes] == [f.index for f in frames]
    assert reading.closed
    first_read = node.events.index(('read', frames[0].stamp_ns))
    lead_limit = frames[0].stamp_ns + round(config.lookahead_s * 1e9)
    lead = [ns for kind, ns in node.events[:first_read] if kind == 'odom']
    assert lead == [ns for ns in index.odometry_stamps_ns
                    if frames[0].stamp_ns - 0.5e9 <= ns <= lead_limit]
    # each frame after every odometry sample up to its stamp, none of them sent twice
    sent = [ns for kind, ns in node.events if kind == 'odom']
    assert len(sent) == len(set(sent))
    for ref in frames:
        before = node.events[:node.events.index(('frame', ref.stamp_ns))]
        assert max(ns for kind, ns in before if kind == 'odom') >= ref.stamp_ns
    clock = [ns for kind, ns in node.events if kind == 'clock']
    assert clock == sorted(clock)


def test_a_reading_with_nothing_left_to_send_is_closed(small_ros1_bag: Path) -> None:
    index = index_bags([small_ros1_bag])
    node = RecordingNode()
    reading = NotedReading(read_ahead(index, [], depth=2), node.events)
    run_frames(node, index, index.frames, done={f.index for f in index.frames},
               config=RunnerConfig(), on_outcome=pytest.fail, reading=reading)
    assert reading.closed and node.events == []


def test_warm_up_takes_a_bag_with_or_without_odometry(small_ros1_bag: Path) -> None:
    index = index_bags([small_ros1_bag])
    warm_up(index)   # serialises the first sample; nothing is sent anywhere
    index.odometry_msgs = []
    warm_up(index)
