"""SegmentWorker without ROS: frames segmented and published only while active, queued ones
dropped when it is not, bad frames counted with a throttled warning, the oracle's wait."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from offemma_segment.pipeline import PipelineConfig, VisualPromptPipeline
from offemma_segment.segment_worker import SegmentWorker, WorkerSettings


def frame(sec: int, value: int = 90) -> Any:
    """A camera message; the worker runs as compressed=True, its decoder swapped for one that
    returns `pixels` (the fixture)."""
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=0), frame_id='cam')
    return SimpleNamespace(header=header, pixels=np.full((8, 8, 3), value, np.uint8))


def wait_for(done: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        time.sleep(0.01)
    return done()


@pytest.fixture
def worker(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[SegmentWorker, dict[str, list]]]:
    monkeypatch.setattr('offemma_segment.segment_worker.compressed_to_rgb',
                        lambda msg: msg.pixels)
    seen: dict[str, list] = {'published': [], 'failed': []}
    pipeline = VisualPromptPipeline(PipelineConfig(stage2_enabled=False, overlay_names=False))
    made = SegmentWorker(pipeline, 2, compressed=True, types=None,
                         settings=WorkerSettings(warn_throttle_s=60.0))
    made.start(lambda result, header: seen['published'].append(header.stamp.sec),
               lambda message, msg, warn: seen['failed'].append((message, warn)))
    yield made, seen
    made.stop()


def test_frames_are_published_only_while_active(
        worker: tuple[SegmentWorker, dict[str, list]]) -> None:
    segment, seen = worker
    segment.put(frame(1))
    assert wait_for(lambda: segment.dropped == 1)   # not active yet: dropped unsegmented
    assert seen['published'] == [] and segment.processed == 0
    segment.active = True
    segment.put(frame(2))
    assert wait_for(lambda: seen['published'] == [2])
    segment.active = False
    segment.put(frame(3))
    assert wait_for(lambda: segment.dropped == 2)
    assert seen['published'] == [2] and segment.processed == 1
    values = segment.snapshot()
    assert values['frames_processed'] == 1 and values['frames_dropped'] == 2
    assert values['queue_size'] == 2 and values['input_age_s'] != 'never'


def test_bad_frames_are_counted_and_warned_once_a_throttle(
        worker: tuple[SegmentWorker, dict[str, list]]) -> None:
    segment, seen = worker
    segment.active = True
    bad = frame(4)
    bad.pixels = np.zeros((8, 8), np.uint8)   # not HxWx3: the pipeline refuses it
    segment.put(bad)
    assert wait_for(lambda: segment.bad == 1)
    segment.put(bad)
    assert wait_for(lambda: segment.bad == 2)
    assert [warn for _, warn in seen['failed']] == [True, False]
    assert seen['failed'][0][0].startswith('segmentation failed: ValueError')
    assert segment.snapshot()['last_error'] == seen['failed'][1][0]


def test_a_frame_waits_for_its_oracle_labels_and_goes_on_without_them(
        worker: tuple[SegmentWorker, dict[str, list]], monkeypatch: pytest.MonkeyPatch) -> None:
    segment, seen = worker
    segment.settings = WorkerSettings(oracle=True, oracle_wait_s=0.2)
    monkeypatch.setattr('offemma_segment.segment_worker.image_to_numpy',
                        lambda msg: msg.pixels)
    oracle = frame(5)
    oracle.pixels = np.zeros((8, 8), np.uint8)
    segment.active = True
    segment.add_oracle(oracle)
    segment.put(frame(5))
    segment.put(frame(6))   # none comes for this one: segmented after oracle_wait_s
    assert wait_for(lambda: seen['published'] == [5, 6])
    values = segment.snapshot()
    assert (values['oracle_frames'], values['oracle_missing']) == (1, 1)


def test_stop_ends_a_worker_waiting_for_oracle_labels() -> None:
    pipeline = VisualPromptPipeline(PipelineConfig())
    segment = SegmentWorker(pipeline, 1, compressed=True, types=None,
                            settings=WorkerSettings(oracle=True, oracle_wait_s=10.0))
    segment.start(lambda *_: None, lambda *_: None)
    segment.active = True
    waiting = threading.Thread(target=segment._oracle_for,
                               args=(frame(7).header,), daemon=True)
    waiting.start()   # as the worker does for a frame whose labels do not come
    time.sleep(0.1)
    segment.stop(timeout_s=5.0)
    waiting.join(timeout=2.0)
    assert not waiting.is_alive() and not segment._thread.is_alive()
