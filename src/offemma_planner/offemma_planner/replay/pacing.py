"""The replay loop and its two pacings, feeding the frames through a FrameFeeder and
handing each frame's outcome on:

- lockstep: odometry up to the frame's stamp plus a look-ahead (so interpolation at the stamp
  is covered; long bursts are paced), /clock, then the frame;
  then wait for the planner's reasoning record for that stamp (it publishes one for every
  frame it handles, failed or skipped ones included) and its Path, or a timeout, which counts
  as a failure. Deterministic, nothing dropped.
- rate: the bag's timeline in real time times a factor, as a live vehicle would see it; a
  frame the graph drops (it plans the newest frame) is a failure.

run_frames is the loop; run_lockstep and RatePlayer are the two pacings; read_ahead reads
the frames on a thread of their own.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from offemma_planner.evaluation.bags import BagIndex, FrameRef, iter_frames
from offemma_planner.replay.feeder import FrameFeeder
from offemma_planner.replay.outcome import FrameOutcome, outcome_of
from offemma_planner.replay.prefetch import Prefetcher
from offemma_planner.replay.replay_node import ReplayNode
from offemma_planner.replay.settings import Pacing, RunnerConfig
from offemma_planner.replay.wire import frame_rgb


def run_lockstep(feeder: FrameFeeder, frames: Iterator[tuple[FrameRef, Any]], *,
                 on_outcome: Callable[[FrameOutcome], None], keep_rgb: set[int]) -> None:
    """Each frame after its odometry and /clock; up to config.in_flight frames wait for their
    answers at once, each answered (or timed out) oldest first, so outcomes come in frame
    order. With frames in flight and a segment node that keeps fewer frames than that
    (config.segment_queue; 1, the newest, unless the replay started it), the next frame goes
    out once the segment node has passed this one on, so none is dropped in front of the
    planner.
    """
    node, config = feeder.node, feeder.config
    waiting: collections.deque[tuple[FrameRef, float, Any]] = collections.deque()

    def answer_oldest() -> None:
        ref, sent, image = waiting.popleft()
        record, path = node.take(ref.stamp, sent + config.timeout_s)
        latency = time.monotonic() - sent if record is not None else None
        outcome = outcome_of(ref, record, path, latency, 'timeout')
        if image is not None:
            outcome.rgb = frame_rgb(image)
        on_outcome(outcome)

    for ref, msg in frames:
        while len(waiting) >= config.in_flight:
            answer_oldest()
        feeder.odometry_for(ref.stamp_ns)
        feeder.clock_to(ref.stamp_ns)
        sent = time.monotonic()
        image = feeder.send_frame(ref, msg)
        waiting.append((ref, sent, image if ref.index in keep_rgb else None))
        if config.in_flight > config.segment_queue:
            node.wait_passed_on(ref.stamp, sent + config.timeout_s)
    while waiting:
        answer_oldest()


class RatePlayer:
    """The bag's timeline at rate_factor x real time; answers are collected as they come and
    a frame that is never answered (the graph plans the newest) fails as no_output."""

    def __init__(self, feeder: FrameFeeder, first_ns: int,
                 on_outcome: Callable[[FrameOutcome], None]) -> None:
        self.feeder, self.node, self.config = feeder, feeder.node, feeder.config
        self.on_outcome = on_outcome
        self.factor = max(self.config.rate_factor, 1e-3)
        self.first_ns = first_ns
        self.wall0 = time.monotonic()
        self.pending: collections.deque[tuple[FrameRef, float, np.ndarray | None]] = \
            collections.deque()

    def sleep_until(self, ns: int) -> None:
        """Until the wall time of a bag stamp, collecting answers meanwhile."""
        target = self.wall0 + (ns - self.first_ns) * 1e-9 / self.factor
        while True:
            self.drain(block=False)
            remaining = target - time.monotonic()
            if remaining <= 0:
                return
            time.sleep(min(remaining, 0.02))

    def drain(self, block: bool) -> None:
        """Hand on the outcomes of the frames sent, oldest first, as far as they are known
        (answered, passed over or timed out); block: wait for each until its deadline."""
        while self.pending:
            ref, sent, rgb = self.pending[0]
            deadline = sent + self.config.timeout_s
            if block:
                self.node.wait_answer(ref.stamp, deadline)
            answered = self.node.has_reasoning(ref.stamp)
            if not answered and not self.node.passed_over(ref.stamp) and \
                    time.monotonic() < deadline:
                return
            record, path = self.node.take(ref.stamp, time.monotonic())
            self.pending.popleft()
            latency = time.monotonic() - sent if record is not None else None
            outcome = outcome_of(ref, record, path, latency, 'no_output')
            outcome.rgb = rgb
            self.on_outcome(outcome)

    def odometry_until(self, limit_ns: int) -> None:
        """Odometry one sample at a time on the bag's timeline, /clock following it."""
        while (ns := self.feeder.next_odometry_ns(limit_ns)) is not None:
            self.sleep_until(ns)
            self.feeder.one_odometry()

    def play(self, frames: Iterator[tuple[FrameRef, Any]], last_ns: int,
             keep_rgb: set[int]) -> None:
        for ref, msg in frames:
            self.odometry_until(ref.stamp_ns)
            self.sleep_until(ref.stamp_ns)
            self.feeder.clock_to(ref.stamp_ns)
            image = self.feeder.send_frame(ref, msg)
            self.pending.append((ref, time.monotonic(),
                                 frame_rgb(image) if ref.index in keep_rgb else None))
        self.odometry_until(last_ns + self.feeder.lookahead_ns)
        self.drain(block=True)


def read_ahead(index: BagIndex, frames: Sequence[FrameRef], depth: int) -> Prefetcher:
    """The frames' messages in bag order, read on a thread of their own from now on
    (decompressing a frame is the loop's largest cost): started while the graph starts, the
    first frames are in memory when the loop wants them. close() it when done."""
    wanted = {f.index for f in frames}
    return Prefetcher(lambda: iter_frames(index, wanted), depth=depth)


def run_frames(node: ReplayNode, index: BagIndex, frames: Sequence[FrameRef], *, done: set[int],
               config: RunnerConfig, on_outcome: Callable[[FrameOutcome], None],
               keep_rgb: set[int] | None = None, reading: Prefetcher | None = None) -> None:
    """Publish the frames (skipping those in `done`) and hand each outcome to on_outcome.
    `reading`: read_ahead of exactly those frames, started earlier (closed here); by
    default the reading starts now."""
    keep_rgb = keep_rgb or set()
    todo = [f for f in frames if f.index not in done]
    if not todo:
        if reading is not None:
            reading.close()
        return
    frames_iter = reading if reading is not None else \
        read_ahead(index, todo, config.prefetch_frames)
    try:
        feeder = FrameFeeder(node, index, config)
        feeder.start_at(todo[0].stamp_ns - round(config.odometry_lead_s * 1e9))
        feeder.confirm_first_odometry(todo[0])
        if config.mode is Pacing.LOCKSTEP:
            # the first frame's odometry (history.buffer_s of it) while its pixels are read
            feeder.odometry_for(todo[0].stamp_ns)
            run_lockstep(feeder, frames_iter, on_outcome=on_outcome, keep_rgb=keep_rgb)
            return
        start = feeder.pointer
        first_ns = min(todo[0].stamp_ns, feeder.odom_ns[start] if start < len(feeder.odom_ns)
                       else todo[0].stamp_ns)
        RatePlayer(feeder, first_ns, on_outcome).play(frames_iter, todo[-1].stamp_ns,
                                                      keep_rgb)
    finally:
        frames_iter.close()
