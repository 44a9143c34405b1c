"""offemma-replay --suite: replay every case of an obstacle scenario suite and score success.

Each case is its own bag and its own run (the graph started for it, in lockstep, as any
replay), in `OUT/cases/<case_id>/` with the usual files; `--resume` carries on a suite where it
stopped (finished cases are not run again). The suite's report.json has the replay's usual
keys over all frames of all cases plus `table2` (one row per scene type and one `all`;
`table2_by_seed` too for a suite of several seeds),
`cases` (every case's decision frames and outcomes) and `scenario` (the manifest and the
settings it was built with); report.md has the Table 2 layout. With --matrix, every row of the
matrix replays the whole suite in its own folder and one Table 2 compares them. A case whose
bag cannot be read any more (damaged or removed during the suite) fails with its reason in
`failed_cases` and the suite goes on; the exit status then says a case failed.
"""

from __future__ import annotations

import sys
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagError, BagIndex, index_bags
from offemma_planner.evaluation.scoring import aggregate
from offemma_planner.replay.graph_runs import SharedGraph, shared_graph
from offemma_planner.replay.session import replay_one, row_of
from offemma_planner.replay.settings import (
    EXIT_FAILED,
    EXIT_OK,
    ReplaySettings,
    RunSpec,
    UsageError,
)
from offemma_planner.scenario.model import Case, Manifest, ManifestError, load_manifest
from offemma_planner.scenario.suite import (
    CaseRun,
    case_dir,
    score_runs,
    suite_markdown,
    suite_report,
    table2_blocks,
    write_case_plots,
)


def load_suite(path: Path, settings: ReplaySettings) -> tuple[Manifest, dict[str, BagIndex]]:
    """The manifest and every case bag's index, checked before anything runs (UsageError)."""
    try:
        manifest = load_manifest(path)
    except ManifestError as exc:
        raise UsageError(str(exc)) from exc
    indexes = {}
    for case in manifest.cases:
        try:
            indexes[case.case_id] = index_bags([manifest.bag_path(case)], settings.topics)
        except BagError as exc:
            raise UsageError(f'case {case.case_id}: {exc}') from exc
        found = len(indexes[case.case_id].frames)
        if found != case.frames:
            raise UsageError(f'{manifest.root / "manifest.yaml"}: case {case.case_id}: its bag '
                             f'has {found} camera frames, the manifest says {case.frames}')
    return manifest, indexes


def bag_damage(path: Path, loaded: BagIndex) -> str | None:
    """Why the case's bag is not the one indexed at load any more (unreadable, other
    frames), read again; None when it still is."""
    try:
        index = index_bags([path], loaded.topics)
    except BagError as exc:
        return f'its bag cannot be read any more ({exc})'
    if [f.stamp_ns for f in index.frames] != [f.stamp_ns for f in loaded.frames]:
        return f'its bag {path} changed during the suite ({len(index.frames)} frames)'
    return None


def replay_case(settings: ReplaySettings, spec: RunSpec, manifest: Manifest, case: Case, *,
                case_out: Path, index: BagIndex, shared: SharedGraph | None = None
                ) -> tuple[int, str | None]:
    """One case replayed into case_out: (exit status, why it failed when its bag broke).

    A damaged bag raises whatever its reader raises (rosbags, lz4, a missing file): that is
    this case's failure, found by reading the bag again; anything else is not and goes up."""
    # no birdseye.png a case: its obstacle_birdseye.png has those frames from above, with
    # the obstacle and the swept plan (and 0.6 s a case goes to drawing it)
    case_settings = replace(settings, bags=[manifest.bag_path(case)], out=case_out,
                            birdseye_frames=0)
    try:
        code, _, _ = replay_one(case_settings, replace(spec, name=case.case_id), case_out,
                                index, shared)
    except Exception as exc:
        reason = bag_damage(manifest.bag_path(case), index)
        if reason is None:
            raise
        return EXIT_FAILED, f'{reason}; the replay stopped with {type(exc).__name__}: ' + (
            str(exc).strip().splitlines() or [''])[0]
    return code, None


def row_label(row: rep.TableRow) -> str:
    """What a Table 2 row says ran: method, backend / model."""
    return f'{rep.METHOD_NAMES.get(row.method, row.method)} {row.backend} / {row.model}'


def replay_suite(settings: ReplaySettings, spec: RunSpec, out: Path, manifest: Manifest,
                 indexes: dict[str, BagIndex]) -> tuple[int, rep.TableRow, dict[str, Any]]:
    """Every case of the suite replayed into out/cases/, then the suite's report in out."""
    out.mkdir(parents=True, exist_ok=True)
    runs: list[CaseRun] = []
    failed: dict[str, str] = {}
    status = EXIT_OK
    # one graph for every case, each case a new run on it (graph_runs)
    # a case's plots drawn on a thread of their own while the next case replays (the
    # replay process mostly waits on the graph meanwhile)
    drawing = ThreadPoolExecutor(max_workers=1, thread_name_prefix='case-plots')
    plots: list[Future[Any]] = []
    with shared_graph(out / 'graph.log', settings.external_graph) as shared, drawing:
        for case in manifest.cases:
            case_out = case_dir(out, case)
            code, reason = replay_case(settings, spec, manifest, case, case_out=case_out,
                                       index=indexes[case.case_id], shared=shared)
            frames_file = case_out / rep.FRAMES_FILE
            records = sorted({int(r['index']): r for r in (
                rep.read_frames(frames_file) if frames_file.exists() else [])}.values(),
                key=lambda r: r['index'])
            runs.append(CaseRun(case=case, records=records, index=indexes[case.case_id]))
            if reason is not None:
                failed[case.case_id] = reason
                status = EXIT_FAILED
                print(f'offemma-replay: case {case.case_id} failed: {reason}; the suite goes '
                      'on', file=sys.stderr)
                continue
            plots.append(drawing.submit(write_case_plots, manifest, runs[-1], case_out))
            if code != EXIT_OK:
                status = code
                break
    for done in plots:
        done.result()   # a plot that failed fails the suite here, as it did in the loop
    scores = score_runs(manifest, runs)
    records = [dict(r) for run in runs for r in run.records]
    summary = aggregate(records, settings.scoring)
    row = row_of(out.name, records, summary, spec.planner_params(settings.namespace))
    report = {
        **summary,
        **suite_report(manifest, manifest.root / 'manifest.yaml', scores),
        'cases_in_suite': len(manifest.cases), 'cases_run': len(runs),
        'failed_cases': [{'case_id': k, 'reason': v} for k, v in failed.items()],
        'complete': len(runs) == len(manifest.cases) and status == EXIT_OK,
        'backend': row.backend, 'model': row.model, 'method': row.method,
        'visual_prompt': row.visual_prompt,
        'configuration': {'name': spec.name, 'params_file': spec.params_file,
                          'overrides': {k: v for k, v in vars(spec).items()
                                        if k not in ('name', 'params_file')
                                        and v not in (None, ())},
                          'mode': settings.runner.mode.value, 'stride': settings.stride,
                          'timeout_s': settings.runner.timeout_s},
        'versions': rep.versions(),
    }
    rep.write_json(out / rep.REPORT_JSON, report)
    rep.write_atomic(out / rep.REPORT_MD, rep.render_markdown(
        [row], settings.scoring.horizons, f'offemma-replay --suite: {out.name}',
        notes=[suite_markdown(row_label(row), report),
               f'Suite: {manifest.root / "manifest.yaml"} ({len(manifest.cases)} cases, '
               f'{len(runs)} replayed; each in cases/<case_id>/).',
               *(f'Case {k} failed: {v}.' for k, v in failed.items())]))
    return status, row, report


def run_suite(settings: ReplaySettings, specs: list[RunSpec],
              suite: tuple[Manifest, dict[str, BagIndex]], *, matrix: bool) -> int:
    """The suite (load_suite) once, or once per matrix row; prints Table 2."""
    manifest, indexes = suite
    manifest_path = manifest.root / 'manifest.yaml'
    results: list[tuple[str, list[dict[str, Any]]]] = []
    reports: dict[str, Any] = {}
    status = EXIT_OK
    for spec in specs:
        out = settings.out / spec.name if matrix else settings.out
        code, row, report = replay_suite(settings, spec, out, manifest, indexes)
        results += table2_blocks(row_label(row) if not matrix
                                 else f'{spec.name}: {row_label(row)}', report)
        reports[spec.name] = {k: report[k] for k in ('table2', 'table2_by_seed', 'cases_run',
                                                     'complete', 'backend', 'model',
                                                     'method')}
        if code != EXIT_OK:
            status = code
            break
    table = rep.table2(results)
    if matrix:
        rep.write_atomic(settings.out / 'matrix.md', '# offemma-replay --suite --matrix\n\n'
                         + table + '\n')
        rep.write_json(settings.out / 'matrix.json', {'rows': reports})
    print(table)
    print(f'offemma-replay: suite {manifest_path} ({len(manifest.cases)} cases) in '
          f'{settings.out}', file=sys.stderr)
    return status
