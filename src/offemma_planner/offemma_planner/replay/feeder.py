"""The bag's odometry, /clock and frames sent to the graph through the replay node, in
stamp order; both pacings (pacing.py) drive it."""

from __future__ import annotations

import bisect
import sys
from typing import Any

from offemma_msgs_py import topics as topic_names
from offemma_msgs_py.image_wire import WireImage
from offemma_planner.evaluation.bags import BagIndex, FrameRef, messages_by_stamp
from offemma_planner.replay.replay_node import ReplayNode
from offemma_planner.replay.settings import RunnerConfig
from offemma_planner.replay.wire import rclpy_camera_info, wire_image


class FrameFeeder:
    """The bag's odometry, /clock and frames as the graph's inputs; both pacings use it.

    Odometry goes out in stamp order up to a limit, /clock never goes back, and each frame
    is sent with its camera_info stamped like it.
    """

    def __init__(self, node: ReplayNode, index: BagIndex, config: RunnerConfig) -> None:
        self.node, self.index, self.config = node, index, config
        self.odom = index.odometry_msgs
        self.odom_ns = index.odometry_stamps_ns
        self.pointer = 0       # the next odometry sample to send
        self.clock_ns = 0
        self.lookahead_ns = round(config.lookahead_s * 1e9)
        # --oracle-labels: the bag's ground-truth labels, sent with the frame of their stamp
        self.oracle = (messages_by_stamp(index, config.oracle_labels_topic)
                       if config.oracle_labels_topic else {})

    def clock_to(self, ns: int) -> None:
        if ns > self.clock_ns:
            self.clock_ns = ns
            self.node.publish_clock(ns * 1e-9)

    def odometry_until(self, limit_ns: int) -> None:
        """Every sample not sent yet up to limit_ns, as one (paced) burst."""
        start = self.pointer
        while self.pointer < len(self.odom) and self.odom_ns[self.pointer] <= limit_ns:
            self.pointer += 1
        self.node.publish_odometry(self.odom[start:self.pointer],
                                   self.odom_ns[start:self.pointer])

    def odometry_for(self, stamp_ns: int) -> None:
        """What a frame at stamp_ns needs sent before it (lockstep): /clock at the bag's first
        odometry stamp (or the frame's, if earlier), then the samples up to the frame's stamp
        plus the look-ahead."""
        self.clock_to(min(self.odom_ns[0], stamp_ns) if self.odom_ns else stamp_ns)
        self.odometry_until(stamp_ns + self.lookahead_ns)

    def next_odometry_ns(self, limit_ns: int) -> int | None:
        """The stamp of the next sample to send if it is at most limit_ns, else None."""
        if self.pointer < len(self.odom) and self.odom_ns[self.pointer] <= limit_ns:
            return self.odom_ns[self.pointer]
        return None

    def one_odometry(self) -> None:
        """The next sample alone, /clock at its stamp first."""
        i = self.pointer
        self.clock_to(self.odom_ns[i])
        self.node.publish_odometry(self.odom[i:i + 1], self.odom_ns[i:i + 1], paced=False)
        self.pointer += 1

    def start_at(self, ns: int) -> None:
        """Send no odometry stamped before ns: a block of frames deep into a bag (a shard, a
        resumed run) needs only the odometry its first frame's planner can hold."""
        self.pointer = max(self.pointer, bisect.bisect_left(self.odom_ns, ns))

    def confirm_first_odometry(self, first: FrameRef) -> None:
        """Send the first sample and wait until the planner reports it (see
        ReplayNode.confirm_odometry); a warning, not an error, when it does not."""
        i = self.pointer
        if i >= len(self.odom) or self.odom_ns[i] > first.stamp_ns + self.lookahead_ns:
            return
        self.clock_to(self.odom_ns[i])
        if not self.node.confirm_odometry(self.odom[i], self.odom_ns[i],
                                          self.config.odometry_confirm_s):
            print(f'offemma-replay: warning: the planner did not report the first odometry '
                  f'sample on {self.node.resolved(topic_names.ODOMETRY)} within '
                  f'{self.config.odometry_confirm_s:.0f} s (no planner diagnostics?); going on',
                  file=sys.stderr)
        self.pointer = i + 1

    def send_frame(self, ref: FrameRef, msg: Any) -> WireImage:
        """Publish a frame (and camera_info) at its stamp; returns the Image sent."""
        image = wire_image(msg, self.index.compressed, ref.stamp_ns)
        info_msg = self.index.camera_info
        info = rclpy_camera_info(info_msg, ref.stamp_ns) if info_msg is not None else None
        oracle = self.oracle.get(ref.stamp_ns)
        self.node.publish_frame(image, info, wire_image(oracle, False, ref.stamp_ns)
                                if oracle is not None else None)
        return image
