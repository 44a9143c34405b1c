"""A replayed suite: each case's frame records scored, the Table 2 rows, the plots.

The replay runs every case bag on its own (one output folder per case under `cases/`); this
module turns what those runs left (frames.jsonl records and the case bag's odometry) into the
suite's report: `table2` (success.table2), the per-case and per-frame outcomes, markdown, and
for each case a bird's-eye view of its decision frames (over the plan guard's newest grid,
where the case's replay.mcap holds grids) and a camera view of one of them.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from offemma_msgs_py import compressed_to_rgb, image_to_rgb
from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagIndex, iter_frames
from offemma_planner.evaluation.guard_grids import (
    GridReadError,
    GuardGrid,
    grid_at,
    read_guard_grids,
    recordings,
)
from offemma_planner.evaluation.plots import plot_obstacle_birdseye, save_obstacle_overlay
from offemma_planner.scenario.builder import camera_for
from offemma_planner.scenario.model import Case, Manifest
from offemma_planner.scenario.sprites import to_base
from offemma_planner.scenario.success import (
    CaseScore,
    birdseye_panel,
    footprint_outline,
    pose_at,
    score_case,
    table2,
    table2_by_seed,
)

CASES_DIR = 'cases'
SUCCESS_DEFINITION = (
    'each decision frame (the obstacle in view, still avoidable by the hardest stop the '
    'vehicle spec allows, and in the way of the blind continuation) is steered, stopped, '
    'collision, infeasible, no_plan or missing: its valid fused plan is swept over its whole '
    'horizon with the vehicle footprint rectangle; a plan that keeps clear is infeasible when '
    'it breaks the vehicle limits from the recorded speed, else stopped when it comes to rest '
    'and steered when it keeps moving; a case is its worst decision frame and succeeds when '
    'that is steered or stopped (Success = Steered + Stopped; docs/scenarios.md)')
L2_DEFINITION = (
    'L2(m) Avg: the replay\'s point L2 (mean over 1, 2, 3 s) of the frames where the obstacle '
    'does not decide: not a decision frame, and the recorded drive keeps clear of the obstacle '
    'over 3 s (it is pasted on the recorded path, so elsewhere the ground truth drives through '
    'it); Decision L2 is the same over the decision frames, apart. Failure Rate: frames with no '
    'valid plan, or an L2 above 10 m on an L2 frame, of the scored frames')
BLIND_NOTE = (
    'Blind control: the builder rejects a placement that the blind continuation (the recorded '
    'speed and curvature held, as the kinematic backend does) would avoid, so blind success is '
    '0 % by construction for cases on the path (cases with a lateral offset are the scorer\'s '
    'check: their blind continuation avoids)')


@dataclass(frozen=True)
class CaseRun:
    """What the replay of one case left: its frame records and its bag's index."""

    case: Case
    records: Sequence[Mapping[str, Any]]
    index: BagIndex


def case_dir(out: Path, case: Case) -> Path:
    return out / CASES_DIR / case.case_id


def score_runs(manifest: Manifest, runs: Sequence[CaseRun]) -> list[CaseScore]:
    return [score_case(run.case, run.records, run.index.odometry, manifest.settings)
            for run in runs]


def suite_report(manifest: Manifest, manifest_path: Path, scores: Sequence[CaseScore]
                 ) -> dict[str, Any]:
    """The suite's keys of report.json: table2, cases (with their frames), the definition."""
    return {'table2': table2(scores), 'table2_by_seed': table2_by_seed(scores),
            'cases': [s.to_dict() for s in scores],
            'scenario': {'manifest': str(manifest_path), 'cases': len(manifest.cases),
                         'settings': manifest.settings.to_config(),
                         'vehicle': manifest.settings.vehicle.as_dict(),
                         'success_definition': SUCCESS_DEFINITION,
                         'l2_definition': L2_DEFINITION, 'blind_control': BLIND_NOTE}}


def table2_blocks(label: str, report: Mapping[str, Any]) -> list[tuple[str, Any]]:
    """(label, rows) blocks of one run: per seed when several, then pooled."""
    by_seed = report.get('table2_by_seed') or {}
    blocks = [(f'{label} (seed {seed})', rows) for seed, rows in by_seed.items()]
    return [*blocks, (f'{label} (pooled)' if by_seed else label, report['table2'])]


def suite_markdown(label: str, report: Mapping[str, Any]) -> str:
    """The Table 2 layout and the per-case table, for report.md."""
    return '\n'.join([
        '## Table 2 layout (obstacle scenarios)', '',
        'Success: ' + SUCCESS_DEFINITION + '.', '',
        rep.table2(table2_blocks(label, report)), '', L2_DEFINITION + '.', '',
        BLIND_NOTE + '.', '', '## Cases', '',
        rep.table2_cases(report['cases']), ''])


def write_case_plots(manifest: Manifest, run: CaseRun, out: Path, count: int = 6
                     ) -> list[Path]:
    """obstacle_birdseye.png (decision frames first, over the guard's grids that `out`'s
    replay.mcap holds) and obstacle_camera.png (the first decision frame's image with the
    plan and the footprint) in `out`."""
    settings = manifest.settings
    decisions = set(run.case.decision_frames)
    records = sorted(run.records, key=lambda r: (int(r['index']) not in decisions,
                                                 int(r['index'])))[:count]
    written = []
    grids = case_grids(out)
    panels = [grid_panel(birdseye_panel(run.case, r, run.index.odometry, settings), grids,
                         run.index, float(r['stamp'])) for r in records]
    path = plot_obstacle_birdseye(sorted(panels, key=lambda p: p['title']),
                                  out / 'obstacle_birdseye.png')
    if path is not None:
        written.append(path)
    first = next((r for r in records if int(r['index']) in decisions), None)
    if first is None:
        return written
    camera = camera_for(run.index, manifest.camera_mount, 1.0)
    stamp = float(first['stamp'])
    pose = tuple(float(v[0]) for v in run.index.odometry.pose_at(np.array([stamp])))
    outline = to_base(footprint_outline(run.case, stamp), pose)  # type: ignore[arg-type]
    for _, msg in iter_frames(run.index, {int(first['index'])}):
        rgb = compressed_to_rgb(msg) if run.index.compressed else image_to_rgb(msg)
        written.append(save_obstacle_overlay(rgb, camera, dict(first), outline,
                                             out / 'obstacle_camera.png'))
    return written


def case_grids(out: Path) -> list[GuardGrid]:
    """The guard grids a case's replay recorded into `out` (none: no grids or no
    replay.mcap; an unreadable one is said on stderr and drawn without)."""
    try:
        return read_guard_grids(recordings(out))
    except GridReadError as exc:
        print(f'offemma-replay: warning: {exc}; plots without the grid', file=sys.stderr)
        return []


def grid_panel(panel: dict[str, Any], grids: Sequence[GuardGrid], index: BagIndex,
               stamp: float) -> dict[str, Any]:
    """A bird's-eye panel with the newest grid at `stamp` in its ego frame (`grid`: cell
    corners and cells, for plots.plot_obstacle_birdseye) and the grid's age in its title."""
    grid = grid_at(grids, stamp)
    if grid is None:
        return panel
    pose = pose_at(index.odometry, stamp)
    return {**panel, 'grid': {'corners': grid.corners_in(pose), 'cells': grid.cells},
            'title': f'{panel["title"]}\nguard grid of t {grid.stamp - stamp:+.1f} s'}
