"""NodeInputs: input stamps go through the timeline; a jump back drops odometry, labels and
the waiting frames (counted, and told once); stragglers and stale epochs are not counted
as frames of the running timeline; each input's age is kept for /diagnostics."""

from __future__ import annotations

import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message

from offemma_msgs_py import EgoState, odometry_to_ego_state
from offemma_msgs_py.diagnostics import ERROR, OK, WARN
from offemma_msgs_py.typestore import ROS2_STORE
from offemma_planner.backends import make_backend
from offemma_planner.core.history import OdometryBuffer
from offemma_planner.node.frame_slot import FrameSlot
from offemma_planner.node.inputs import (
    RESTING_ODOMETRY_CDR,
    NodeInputs,
    odometry_state,
    warm_up_odometry,
)
from offemma_planner.node.labels_buffer import LabelsBuffer
from offemma_planner.node.planner_leases import PlannerLeases
from offemma_planner.node.stats import NodeStats
from offemma_planner.node.timeline import Source, TimelineGuard
from offemma_planner.planning.planner import Planner
from offemma_planner.planning.planner_config import PlannerConfig

AGES = (1.0, 3.0)


def state(stamp: float, speed: float = 2.0) -> EgoState:
    return EgoState(stamp=stamp, x=speed * stamp, y=0.0, yaw=0.0, speed=speed, yaw_rate=0.0)


class Inputs(NodeInputs):
    """NodeInputs over real buffers, remembering what it was told of time jumps."""

    def __init__(self, capacity: int = 1) -> None:
        self.jumps: list[str] = []
        odometry = OdometryBuffer(30.0)
        slot = FrameSlot(odometry, capacity=capacity)
        config = PlannerConfig()
        super().__init__(timeline=TimelineGuard(tolerance_s=1.0), stats=NodeStats(),
                         odometry=odometry, slot=slot, labels=LabelsBuffer(slot.cond),
                         planners=PlannerLeases(Planner(config, make_backend(config))),
                         on_time_jump=self.jumps.append)

    def values(self) -> dict:
        return self.stats.snapshot().values()


def test_frames_queue_and_a_newer_one_supersedes_the_waiting_one() -> None:
    inputs = Inputs()
    with inputs.slot.cond:
        assert inputs.on_image('a', 10.0, now=0.0) is None
        superseded = inputs.on_image('b', 10.5, now=0.1)
    assert superseded is not None and (superseded.msg, superseded.stamp) == ('a', 10.0)
    assert inputs.slot.pending is not None and inputs.slot.pending.msg == 'b'
    assert inputs.values()['frames_received'] == 2


def test_a_jump_back_drops_what_the_old_timeline_left_and_says_why() -> None:
    inputs = Inputs()
    with inputs.slot.cond:
        for stamp in (99.0, 100.0):
            inputs.on_odometry(state(stamp), now=0.0)
        inputs.labels.put(100.0, 'labels')
        inputs.on_image('frame', 100.0, now=0.0)
        old = inputs.slot.pending
        assert old is not None and inputs.odometry.earliest_stamp == 99.0
        inputs.on_odometry(state(5.0), now=1.0)           # time restarted
    assert inputs.jumps == ['odometry stamp 100.000 -> 5.000']
    assert inputs.odometry.earliest_stamp == 5.0          # only the new run's sample
    assert len(inputs.labels) == 0 and inputs.slot.pending is None
    values = inputs.values()
    assert values['time_jumps'] == 1 and values['skipped_time_jump'] == 1
    # the dropped frame's skip, were it reported later, is not counted again
    assert not inputs.skipped(old, 'superseded')
    assert inputs.values()['frames_skipped'] == 1


def test_the_first_odometry_sample_of_a_timeline_is_told_apart() -> None:
    """The node reports the first sample at once (a replay waits for that report)."""
    inputs = Inputs()
    with inputs.slot.cond:
        firsts = [inputs.on_odometry(state(stamp), now=0.0) for stamp in (99.0, 100.0)]
        assert firsts == [True, False]
        assert inputs.on_odometry(state(5.0), now=1.0)          # time restarted: first again
        assert not inputs.on_odometry(state(5.5, speed=float('nan')), now=1.0)  # refused


def test_odometry_the_buffer_refuses_is_counted() -> None:
    inputs = Inputs()
    with inputs.slot.cond:
        inputs.on_odometry(state(100.0), now=0.0)
        inputs.on_odometry(state(100.5, speed=float('nan')), now=0.0)
    assert inputs.values()['odometry_rejected'] == 1 and not inputs.jumps


def test_a_straggler_after_a_clock_jump_is_dropped_not_taken_for_a_jump() -> None:
    inputs = Inputs()
    with inputs.slot.cond:
        assert inputs.admit(Source.CLOCK, 100.0, now=0.0)
        assert inputs.on_image('old', 99.5, now=0.0) is None
        assert inputs.admit(Source.CLOCK, 2.0, now=1.0)   # the replay starts again
        assert inputs.on_image('straggler', 99.8, now=1.2) is None
    assert inputs.jumps == ['/clock 100.000 -> 2.000']
    values = inputs.values()
    assert values['stragglers_dropped'] == 1 and values['frames_received'] == 2
    assert inputs.slot.pending is None  # the old frame dropped, the straggler never queued


def test_an_inputs_status_follows_its_last_message() -> None:
    inputs = Inputs()
    never = inputs.status(Source.IMAGE, 'n: image input', '/image', AGES, now=5.0)
    assert never['level'] == WARN and never['values']['age_s'] == 'never'
    with inputs.slot.cond:
        inputs.on_image('frame', 42.0, now=5.0)
    fresh = inputs.status(Source.IMAGE, 'n: image input', '/image', AGES, now=5.5)
    assert fresh['level'] == OK and fresh['values'] == {'age_s': '0.500', 'newest_stamp': '42.000'}
    late = inputs.status(Source.IMAGE, 'n: image input', '/image', AGES, now=9.0)
    assert late['level'] == ERROR
    assert inputs.status(Source.ODOMETRY, 'n: odometry input', '/odom', AGES,
                         now=9.0)['values']['age_s'] == 'never'


def test_odometry_bytes_give_the_state_the_rclpy_message_gives() -> None:
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_600_000_000, 250_000_000
    msg.header.frame_id, msg.child_frame_id = 'odom', 'base_link'
    msg.pose.pose.position.x, msg.pose.pose.position.y = 3.5, -1.25
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = 0.2588190451, 0.9659258263
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = 2.75, 0.125
    msg.pose.covariance[0] = 0.5
    got = odometry_state(serialize_message(msg))
    assert got == odometry_to_ego_state(msg)
    assert (got.stamp, got.x, got.speed) == (1_600_000_000.25, 3.5, 2.75)


def test_the_warm_up_odometry_is_rclpys_odometry_at_rest() -> None:
    at_rest = Odometry()   # rclpy's defaults: stamp 0, empty frame ids, orientation w = 1
    rclpy_bytes = serialize_message(at_rest)   # its padding bytes are whatever was there
    assert len(RESTING_ODOMETRY_CDR) == len(rclpy_bytes)
    decoded = ROS2_STORE.deserialize_cdr(RESTING_ODOMETRY_CDR, 'nav_msgs/msg/Odometry')
    assert (decoded.header.frame_id, decoded.child_frame_id) == ('', '')
    assert list(decoded.pose.covariance) == list(at_rest.pose.covariance)
    assert warm_up_odometry() == odometry_state(rclpy_bytes) == odometry_to_ego_state(at_rest)


def test_bytes_that_are_no_odometry_and_no_rotation_are_value_errors() -> None:
    with pytest.raises(ValueError, match='not a serialised nav_msgs/Odometry'):
        odometry_state(b'\x00\x01\x00\x00\x05')
    no_rotation = Odometry()
    no_rotation.pose.pose.orientation.w = 0.0   # a zero quaternion
    with pytest.raises(ValueError, match='odometry at t='):
        odometry_state(serialize_message(no_rotation))


def test_a_new_run_is_told_apart_by_the_reset_not_by_time() -> None:
    """Deactivate then activate (one graph replaying case after case): the new run's first
    stamps may repeat or follow the old run's; neither is a straggler nor a time jump, the
    old run's odometry, labels, waiting frame and in-flight frames are gone."""
    inputs = Inputs()
    with inputs.slot.cond:
        inputs.admit(Source.CLOCK, 50.0, now=0.0)
        for t in (10.0, 11.0, 12.0):
            assert inputs.on_odometry(state(t), now=0.1) is (t == 10.0)
        inputs.labels.put(12.0, 'old labels')
        inputs.admit(Source.CLOCK, 10.0, now=0.2)   # /clock jumped back: straggler window
        taken = inputs.on_image('in flight', 12.0, now=0.2)
        assert taken is None and inputs.slot.pending is not None
        old_epoch = inputs.slot.pending.epoch
        inputs.new_run()
        assert len(inputs.odometry) == 0 and inputs.labels.get(12.0) is None
        assert inputs.slot.pending is None
        assert not inputs.timeline.is_current(old_epoch)
        # the same stamps again: admitted (no straggler, no jump back told)
        jumps = list(inputs.jumps)
        assert inputs.admit(Source.CLOCK, 55.0, now=0.3)
        assert inputs.on_odometry(state(12.0), now=0.3)
        frame_accepted = inputs.on_image('new', 12.0, now=0.3)
        assert frame_accepted is None and inputs.slot.pending.msg == 'new'
        assert inputs.timeline.is_current(inputs.slot.pending.epoch)
        assert inputs.jumps == jumps
    assert inputs.values().get('stragglers_dropped', 0) == 0
