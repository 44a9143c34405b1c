"""segment_node's worker, ROS-free: camera frames queued (FrameQueue), segmented oldest
first on a thread of its own, oracle labels kept by stamp, and the counts /diagnostics reports.

The node feeds it camera messages (`put`, raw CDR bytes or a CompressedImage) and oracle
labels (`add_oracle`), and gives it two callables: `publish(result, header)` sends a
segmented frame's outputs, `failed(message, msg, warn)` a frame that could not be segmented
(msg None when it could not even be decoded; warn: the log's throttle lets a warning out).
While not `active` (before activate, after deactivate) a frame taken from the queue is
dropped unsegmented, so deactivate leaves the worker idle; `stop` ends the thread.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from offemma_msgs_py.image import (
    ImageConversionError,
    compressed_to_rgb,
    image_to_numpy,
    image_to_rgb,
)
from offemma_msgs_py.image_wire import decode_image

from .frame_queue import FrameQueue
from .pipeline import SegmentationResult, VisualPromptPipeline

#: Oracle labels kept by stamp (the replay sends each just before its frame), at the least;
#: twice queue_size where that is more, for the frames waiting in the queue.
ORACLE_KEEP = 16

Publish = Callable[[SegmentationResult, Any], None]
Failed = Callable[[str, Any, bool], None]


@dataclass
class WorkerSettings:
    """What the worker reads per frame; the node's run-time parameters change them."""

    oracle: bool = False          # an oracle topic is set: frames wait for their labels
    oracle_wait_s: float = 1.0
    warn_throttle_s: float = 5.0


class SegmentWorker:
    """The newest queue_size frames, segmented oldest first on one thread."""

    def __init__(self, pipeline: VisualPromptPipeline, queue_size: int, *, compressed: bool,
                 types: Any, settings: WorkerSettings) -> None:
        self.pipeline = pipeline
        self.settings = settings
        self.active = False
        self._compressed = compressed
        self._types = types
        self._publish: Publish = lambda _result, _header: None
        self._failed: Failed = lambda _message, _msg, _warn: None
        self._lock = threading.Condition()
        self.frames = FrameQueue(queue_size)
        self._oracle: dict[tuple[int, int], Any] = {}
        self._stopping = False
        self.processed = self.bad = self.discarded = 0
        self.oracle_used = self.oracle_missing = 0
        self.last_latency_ms: float | None = None
        self.last_error = ''
        self.last_bad_time = float('-inf')
        self._last_warn_time = float('-inf')
        self.last_frame_time: float | None = None
        self._thread = threading.Thread(target=self._work, name='segment_worker', daemon=True)

    def start(self, publish: Publish, failed: Failed) -> None:
        self._publish, self._failed = publish, failed
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Frames pushed out of the queue, and frames dropped while not active."""
        return self.frames.dropped + self.discarded

    def put(self, msg: Any) -> None:
        self.last_frame_time = time.monotonic()
        self.frames.put(msg)

    def add_oracle(self, msg: Any) -> None:
        """Oracle labels (a decoded mono8 Image), kept for the frame of their stamp."""
        with self._lock:
            self._oracle[(int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))] = msg
            while len(self._oracle) > max(ORACLE_KEEP, 2 * self.frames.capacity):
                self._oracle.pop(next(iter(self._oracle)))
            self._lock.notify_all()

    def stop(self, timeout_s: float = 10.0) -> None:
        with self._lock:
            self._stopping = True
            self._lock.notify_all()
        self.frames.close()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    def _work(self) -> None:
        while (received := self.frames.get()) is not None:
            if not self.active:
                with self._lock:
                    self.discarded += 1
                continue
            try:   # raw bytes: decoded first, so that a failure below has the frame's header
                msg = received if self._compressed else decode_image(received, self._types)
            except ImageConversionError as exc:
                self.report_bad(f'bad camera frame: {exc}', None)
                continue
            try:
                self._process(msg)
            except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the worker
                self.report_bad(f'segmentation failed: {type(exc).__name__}: {exc}', msg)

    def _process(self, msg: Any) -> None:
        start = time.perf_counter()
        try:
            rgb = compressed_to_rgb(msg) if self._compressed else image_to_rgb(msg)
        except (ImageConversionError, ValueError, TypeError) as exc:
            self.report_bad(f'bad camera frame: {exc}', msg)
            return
        oracle = self._oracle_for(msg.header)
        result = (self.pipeline.segment(rgb) if oracle is None
                  else self.pipeline.segment(rgb, oracle_labels=oracle))
        if self.active:
            self._publish(result, msg.header)
        with self._lock:
            self.processed += 1
            self.last_latency_ms = (time.perf_counter() - start) * 1000.0

    def _oracle_for(self, header: Any) -> Any:
        """The oracle labels of this stamp (waiting up to oracle_wait_s), as HxW ids; None
        without an oracle topic or when they do not come."""
        if not self.settings.oracle:
            return None
        key = (int(header.stamp.sec), int(header.stamp.nanosec))
        deadline = time.monotonic() + self.settings.oracle_wait_s
        with self._lock:
            while key not in self._oracle and not self._stopping:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.oracle_missing += 1
                    return None
                self._lock.wait(remaining)
            msg = self._oracle.pop(key, None)
        if msg is None:
            return None
        labels = image_to_numpy(msg)
        if labels.ndim != 2:
            raise ValueError(f'oracle labels must be mono8, got {msg.encoding}')
        with self._lock:
            self.oracle_used += 1
        return labels

    def report_bad(self, message: str, msg: Any) -> None:
        """Count a bad frame and hand it to `failed` (warn: at most one per throttle)."""
        now = time.monotonic()
        with self._lock:
            self.bad += 1
            self.last_error = message
            self.last_bad_time = now
            warn = now - self._last_warn_time >= self.settings.warn_throttle_s
            if warn:
                self._last_warn_time = now
        self._failed(message, msg, warn)

    def snapshot(self) -> dict[str, Any]:
        """The counts, under the lock: what the node's status reports."""
        with self._lock:
            age = (None if self.last_frame_time is None
                   else time.monotonic() - self.last_frame_time)
            values: dict[str, Any] = {
                'frames_processed': self.processed, 'frames_dropped': self.dropped,
                'queue_size': self.frames.capacity, 'frames_queued': len(self.frames),
                'frames_bad': self.bad,
                'last_latency_ms': ('' if self.last_latency_ms is None
                                    else f'{self.last_latency_ms:.1f}'),
                'last_error': self.last_error,
                'input_age_s': 'never' if age is None else f'{age:.3f}'}
            if self.settings.oracle:
                values.update({'oracle_frames': self.oracle_used,
                               'oracle_missing': self.oracle_missing})
        return values

    def input_age_s(self) -> float | None:
        last = self.last_frame_time
        return None if last is None else time.monotonic() - last


__all__ = ['ORACLE_KEEP', 'SegmentWorker', 'WorkerSettings']
