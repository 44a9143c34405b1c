"""Each outcome scored as it comes during a run: its line in frames.jsonl (frame_record),
the camera overlay drawn on a thread of its own, the progress bar."""

from __future__ import annotations

import sys
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagIndex
from offemma_planner.evaluation.plots import save_camera_overlay
from offemma_planner.evaluation.scoring import (
    ScoringConfig,
    ego_ground_truth,
    guard_of,
    is_parse_failure,
    score_frame,
)
from offemma_planner.replay.job import Prepared, RunResult
from offemma_planner.replay.outcome import FrameOutcome
from offemma_planner.replay.settings import ReplaySettings


def frame_record(outcome: FrameOutcome, index: BagIndex, run_info: dict[str, Any],
                 scoring: ScoringConfig, t_first: float) -> dict[str, Any]:
    """A frame's line in frames.jsonl: its score, its plan, the ground truth, its timings."""
    score = score_frame(index.odometry, outcome.stamp, outcome.prediction, outcome.failure,
                        scoring)
    pred = outcome.prediction
    horizon = float(pred.offsets.max()) if pred is not None and len(pred.offsets) else 5.0
    reach = min(max(horizon, *scoring.horizons), float(index.odometry.t[-1]) - outcome.stamp)
    gt_path = None
    if reach > 0.05:
        offsets = np.arange(0.25, reach + 1e-9, 0.25)
        gt = ego_ground_truth(index.odometry, outcome.stamp, offsets) if len(offsets) else None
        gt_path = gt.tolist() if gt is not None else None
    reasoning = outcome.reasoning or {}
    return {
        'index': outcome.ref.index, 'stamp': outcome.stamp,
        't_rel': outcome.stamp - t_first, 'status': score['status'],
        'no_gt_reason': score['no_gt_reason'],
        'failure': score['failure'], 'parse_failure': is_parse_failure(score['failure']),
        'l2': score['l2'], 'l2_mean': score['l2_mean'], 'l2_avg': score['l2_avg'],
        'l2_mean_avg': score['l2_mean_avg'],
        'pred': pred.xy.tolist() if pred is not None else None,
        'pred_offsets': pred.offsets.tolist() if pred is not None else None,
        'chains': outcome.chains, 'gt_path': gt_path,
        'latency_s': outcome.latency_s,
        'backend': reasoning.get('backend', run_info.get('backend')),
        'model': reasoning.get('model', run_info.get('model')),
        'method': reasoning.get('method', run_info.get('method')),
        'samples': reasoning.get('samples', run_info.get('samples')),
        'timings_ms': reasoning.get('timings_ms'),
        'guard': guard_of(outcome.reasoning),
    }


class OverlayWriter:
    """The camera overlays (camera_<index>.png), drawn and written on a thread of their own:
    a 1920x1200 one takes about 80 ms to draw and write (backends/png.py), which the replay
    loop would otherwise wait with frames in flight. A frame that cannot be drawn is
    reported, not raised."""

    def __init__(self, job: Prepared) -> None:
        self._job = job
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='replay-overlays')
        self._pending: list[Future[Path]] = []

    def put(self, rgb: np.ndarray, record: dict[str, Any]) -> None:
        path = self._job.out / f'camera_{record["index"]:05d}.png'
        self._pending.append(self._pool.submit(save_camera_overlay, rgb, self._job.camera,
                                               record, path))

    def close(self) -> None:
        """Wait for the overlays queued."""
        self._pool.shutdown(wait=True)
        for error in filter(None, (future.exception() for future in self._pending)):
            print(f'offemma-replay: warning: a camera overlay could not be written: {error}',
                  file=sys.stderr)
        self._pending.clear()


class FrameScorer:
    """Scores each outcome as it comes: a line in frames.jsonl, the camera overlay (queued
    to its writer), the progress bar."""

    def __init__(self, settings: ReplaySettings, job: Prepared, index: BagIndex, *,
                 log: rep.FrameLog, progress: tqdm, result: RunResult,
                 overlays: OverlayWriter) -> None:
        self.settings, self.job, self.index = settings, job, index
        self.log, self.progress, self.result = log, progress, result
        self.overlays = overlays
        self.t_first = index.frames[0].stamp
        self.ok_l2: list[float] = [r['l2_avg'] for r in job.previous
                                   if r.get('status') == 'ok' and r.get('l2_avg') is not None]
        self.failed = sum(r.get('status') == 'failure' for r in job.previous)

    def __call__(self, outcome: FrameOutcome) -> None:
        record = frame_record(outcome, self.index, self.job.run_info, self.settings.scoring,
                              self.t_first)
        self.log.append(record)
        self.result.new_records.append(record)
        if record['status'] == 'ok' and record['l2_avg'] is not None:
            self.ok_l2.append(record['l2_avg'])
        self.failed += record['status'] == 'failure'
        if outcome.rgb is not None:
            self.overlays.put(outcome.rgb, record)
        self.progress.set_postfix(L2avg=f'{np.mean(self.ok_l2):.2f}m' if self.ok_l2 else '-',
                                  fail=self.failed, refresh=False)
        self.progress.update(1)
