"""One replay of one configuration into one output directory, in named steps.

prepare (check the output directory, resolve the planner parameters, pick the frames)
-> run (start the graph unless external, feed the frames, score each answer as it comes)
-> write the report (report.json/md, frames.csv, plots). cli runs one; matrix runs a row
each.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from offemma_msgs_py import topics as topic_names
from offemma_msgs_py.config import config_path
from offemma_planner.core.camera import CameraModel
from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagIndex, camera_info_field, select_frames
from offemma_planner.evaluation.plots import plot_birdseye, plot_l2_over_time
from offemma_planner.evaluation.scoring import aggregate
from offemma_planner.replay.errors import ReplayError
from offemma_planner.replay.frame_scorer import FrameScorer, OverlayWriter
from offemma_planner.replay.graph_process import (
    GraphProcess,
    graphs_running,
    replays_running,
    use_graph_transport,
)
from offemma_planner.replay.graph_runs import SharedGraph
from offemma_planner.replay.job import Prepared, RunResult
from offemma_planner.replay.out_dir import check_out
from offemma_planner.replay.pacing import read_ahead, run_frames
from offemma_planner.replay.prefetch import Prefetcher
from offemma_planner.replay.recorder import McapRecorder
from offemma_planner.replay.replay_node import ReplayNode
from offemma_planner.replay.settings import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    RUN_FILE,
    ReplaySettings,
    RunSpec,
    UsageError,
)
from offemma_planner.replay.wire import warm_up


def _most_common(records: list[dict[str, Any]], key: str, default: Any) -> Any:
    values = Counter(str(r[key]) for r in records if r.get(key) is not None)
    return values.most_common(1)[0][0] if values else default


def row_of(name: str, records: list[dict[str, Any]], summary: dict[str, Any],
           planner: dict[str, Any]) -> rep.TableRow:
    return rep.TableRow(
        name=name, method=_most_common(records, 'method', planner.get('method', '?')),
        visual_prompt=str(planner.get('visual_prompt', '?')),
        backend=_most_common(records, 'backend', planner.get('backend', '?')),
        model=_most_common(records, 'model', planner.get('model', '?')), summary=summary)


# -- the steps ----------------------------------------------------------------------------

def refuse_other_graphs(namespace: str, external_graph: bool = False) -> None:
    """Another replay in this domain shares /clock (one topic for the domain, whatever the
    namespaces) and would spoil this one's scores, and a graph already running in the domain
    would answer this replay's frames too (a killed replay's, say): refuse, naming their
    processes. With --external-graph the graph is the one asked for; other replays still are
    refused."""
    domain = os.environ.get('ROS_DOMAIN_ID', '').strip() or 0
    replays = replays_running()
    if replays:
        raise UsageError(
            f'another replay already runs in ROS_DOMAIN_ID {domain}: {", ".join(replays)}; '
            'two replays in one domain share /clock and spoil each other\'s scores, whatever '
            'their --namespace. Wait for it, or give this one another ROS_DOMAIN_ID')
    running = [] if external_graph else graphs_running(None)
    if running:
        raise UsageError(
            f'an OFF-EMMA graph already runs in ROS_DOMAIN_ID {domain} '
            f'(this replay: namespace /{namespace.strip("/")}): {", ".join(running)}; it '
            'would answer this replay too, or follow its /clock. Stop it, replay into it with '
            '--external-graph, or give this replay another ROS_DOMAIN_ID')


def prepare(settings: ReplaySettings, run_spec: RunSpec, out: Path, index: BagIndex
            ) -> Prepared:
    """Check the output directory, resolve the planner's parameters, pick the frames (and
    those whose camera image gets the plan drawn in); writes run.json."""
    refuse_other_graphs(settings.namespace, settings.external_graph)
    identity = check_out(settings, out, run_spec, index)
    planner = run_spec.planner_params(settings.namespace)
    selected = select_frames(index.frames, settings.stride, settings.max_frames)
    if settings.shard is not None:
        selected = settings.shard.block(selected)
    out.mkdir(parents=True, exist_ok=True)
    skipped: list[int] = []
    previous = rep.read_frames(out / rep.FRAMES_FILE, repair=True, skipped=skipped) \
        if settings.resume else []
    if skipped:
        print(f'offemma-replay: warning: {out / rep.FRAMES_FILE}: line(s) '
              f'{", ".join(map(str, skipped))} are no frame record and are skipped; their '
              'frames are replayed again', file=sys.stderr)
    rep.write_json(out / RUN_FILE, {'identity': identity, 'name': run_spec.name,
                                    'started': time.strftime('%Y-%m-%dT%H:%M:%SZ',
                                                             time.gmtime())})
    overlay_every = max(1, len(selected) // max(settings.overlay_frames, 1))
    keep_rgb = {f.index for i, f in enumerate(selected) if i % overlay_every == 0}
    keep_rgb = set(sorted(keep_rgb)[:settings.overlay_frames])
    info = index.camera_info
    camera = CameraModel.from_mount(settings.mount)
    if info is not None:
        camera = camera.with_intrinsics(camera_info_field(info, 'k'), int(info.width),
                                        int(info.height))
    return Prepared(run=run_spec, out=out, planner=planner, identity=identity, selected=selected,
                    previous=previous, keep_rgb=keep_rgb, camera=camera)


def _mcap_path(out: Path) -> Path:
    """replay.mcap, or replay.partN.mcap beside the ones a resumed replay already wrote."""
    if not (out / 'replay.mcap').exists():
        return out / 'replay.mcap'
    return out / f'replay.part{1 + len(list(out.glob("replay.part*")))}.mcap'


def _segment_prompt(planner: dict[str, Any]) -> str | None:
    """The segment node's output the planner takes as its image (visual_prompt overlay or
    mask); None where it takes the camera itself and no segment node is in the loop."""
    prompt = topic_names.VISUAL_PROMPT_TOPICS.get(str(planner.get('visual_prompt', 'overlay')))
    return prompt if prompt in (topic_names.SEGMENTATION_MASK,
                                topic_names.SEGMENTATION_OVERLAY) else None


def _segmentation_topics(planner: dict[str, Any], record_images: str) -> tuple[str, ...]:
    """The segment node's images the replay takes: the labels (they tell which frames it has
    passed on), and the visual prompt the planner is given (the overlay unless it takes the
    mask) where replay.mcap keeps colour images. Taking a 6.9 MB image nobody records costs
    the replay and the segment node CPU every frame."""
    if record_images in ('none', 'off'):
        return (topic_names.SEGMENTATION_LABELS,)
    return (_segment_prompt(planner) or topic_names.SEGMENTATION_OVERLAY,
            topic_names.SEGMENTATION_LABELS)


def run(settings: ReplaySettings, job: Prepared, index: BagIndex,
        stopping: list[GraphProcess] | None = None,
        shared: SharedGraph | None = None) -> RunResult:
    """Start the graph (unless external) and the replay node, feed the frames left, stop
    everything; Ctrl-C and a dead graph end it with the frames done kept. `stopping`: the
    graph is only told to stop and put there, for the caller to finish_stop once the
    report is written (the graph's nodes shut down meanwhile). `shared`: the graph is the
    one of several replays (graph_runs): started only when it is not running with these
    arguments, else given a new run, and left running at the end."""
    result = RunResult()
    todo = job.todo
    graph: GraphProcess | None = None
    node: ReplayNode | None = None
    recorder = None
    progress = None
    reading: Prefetcher | None = None
    try:
        if todo:
            use_graph_transport()
            recorder = McapRecorder(_mcap_path(job.out), settings.record_images,
                                    settings.record_jpeg_width) \
                if settings.record_images != 'off' else None
            fresh, activated = True, None
            if shared is not None and not settings.external_graph:
                graph, fresh = shared.graph_for(job.run.graph_args(settings.namespace))
                if not fresh:   # before our endpoints: they match the new run's only
                    result.startup['new_run'] = time.time()
                    shared.new_run(settings.namespace, settings.startup_timeout_s)
                    activated = time.monotonic()
            elif not settings.external_graph:
                graph = GraphProcess(job.run.graph_args(settings.namespace),
                                     job.out / 'graph.log')
                graph.start()
            result.startup['graph_started'] = time.time()
            # the planner holds history.buffer_s of odometry: more before the first frame
            # changes nothing
            config = replace(settings.runner, odometry_lead_s=float(
                job.planner.get('history.buffer_s', settings.runner.odometry_lead_s)),
                segmentation_topics=_segmentation_topics(job.planner, settings.record_images),
                segment_node=(not settings.external_graph
                              and _segment_prompt(job.planner) is not None))
            # while the graph starts: our endpoints, there before the nodes make theirs, so
            # that each of theirs matches ours as it is made (docs/replay.md, Start-up);
            # rosbags' odometry writer; the first frames read
            node = ReplayNode(config, recorder)
            result.startup['replay_node'] = time.time()
            if graph is not None:
                node.abort_check = graph.death
            warm_up(index)
            reading = read_ahead(index, todo, settings.runner.prefetch_frames)
            if graph is not None and fresh:
                graph.wait_ready(settings.startup_timeout_s)
                result.startup['graph_ready'] = time.time()
            node.wait_for_graph(settings.startup_timeout_s, inner_since=activated)
            result.startup['graph_matched'] = time.time()
            answering = node.answering_nodes()
            if graph is not None and len(answering) > 1:
                raise ReplayError(f'another graph answers in this ROS domain besides the one '
                                  f'this replay started: reasoning records from '
                                  f'{", ".join(answering)}; stop it or use --external-graph')
            progress = tqdm(total=len(job.selected), initial=len(job.selected) - len(todo),
                            unit='frame', desc=job.run.name, disable=not settings.progress,
                            file=sys.stderr, dynamic_ncols=True)
            log = rep.FrameLog(job.out / rep.FRAMES_FILE)
            overlays = OverlayWriter(job)
            loop_started = time.monotonic()
            try:
                handed, reading = reading, None   # run_frames closes it
                run_frames(node, index, job.selected, done=job.done, config=config,
                           on_outcome=FrameScorer(settings, job, index, log=log, progress=progress,
                                              result=result, overlays=overlays),
                           keep_rgb=job.keep_rgb, reading=handed)
            finally:
                overlays.close()   # in the loop's time: the overlays are the loop's work
                result.replay_s = time.monotonic() - loop_started
                if node.first_frame_at is not None:
                    result.startup['first_frame'] = node.first_frame_at
                log.close()
    except KeyboardInterrupt:
        result.interrupted = True
        result.status = EXIT_INTERRUPTED
    except ReplayError as exc:
        result.error = str(exc)
        result.status = EXIT_FAILED
        print(f'offemma-replay: error: {exc}', file=sys.stderr)
    except OSError as exc:   # the output filled the disk, or went away
        result.error = f'cannot write in {job.out}: {exc.strerror or exc}'
        result.status = EXIT_FAILED
        print(f'offemma-replay: error: {result.error}; the frames done are kept in '
              f'{rep.FRAMES_FILE}', file=sys.stderr)
    finally:
        with signals_deferred(result):
            if reading is not None:   # the loop never started
                reading.close()
            if progress is not None:
                progress.close()
            if node is not None:
                node.close()
            if shared is not None:
                pass   # the suite's graph: it stops it
            elif graph is not None and stopping is not None:
                graph.request_stop()
                stopping.append(graph)
            elif graph is not None:
                graph.stop()
            try:
                result.recording = recorder.close() if recorder is not None else None
            except OSError as exc:
                print(f'offemma-replay: error: replay.mcap not finished: '
                      f'{exc.strerror or exc}', file=sys.stderr)
    return result


@contextlib.contextmanager
def signals_deferred(result: RunResult) -> Iterator[None]:
    """While the replay stops the graph and writes its report, a further SIGINT or SIGTERM
    (a second Ctrl-C, a CI timeout) is noted, not obeyed: the run ends as interrupted, with
    its report. SIGKILL cannot be deferred; --resume then writes the report."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def note(signum: int, frame: object) -> None:
        result.interrupted = True
        result.status = EXIT_INTERRUPTED

    previous = {sig: signal.signal(sig, note) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def write_report(settings: ReplaySettings, job: Prepared, index: BagIndex, result: RunResult,
                 wall_s: float) -> tuple[rep.TableRow, dict[str, Any]]:
    """Score the selected frames in frames.jsonl (this run's and a resumed one's) into
    report.json, report.md, frames.csv and the plots; returns the table row and the report.
    Output that cannot be written (a full disk) is one error line, the run failed."""
    out, run_spec = job.out, job.run
    chosen = {f.index for f in job.selected}
    records = sorted({int(r['index']): r for r in rep.read_frames(out / rep.FRAMES_FILE)
                      if int(r['index']) in chosen}.values(), key=lambda r: r['index'])
    summary = aggregate(records, settings.scoring)
    row = row_of(run_spec.name, records, summary, job.planner)
    new = result.new_records
    report = {
        **summary,
        'frames_selected': len(job.selected),
        'frames_this_run': len(new),
        'wall_s': wall_s,
        'replay_s': result.replay_s,
        # wall times (Unix s) of the start's steps: graph_started, replay_node, graph_ready
        # (offemma-graph's ready line), graph_matched (wait_for_graph), first_frame
        'startup': result.startup,
        'throughput_fps': len(new) / result.replay_s if new and result.replay_s > 0 else None,
        'interrupted': result.interrupted,
        'error': result.error,
        'backend': row.backend, 'model': row.model, 'method': row.method,
        'visual_prompt': row.visual_prompt,
        'l2_definition': 'point error at t (main); l2_mean_*: mean of the plan-step errors '
                         'in (0, t] (ST-P3 / OpenEMMA style)',
        'configuration': {
            'name': run_spec.name, 'params_file': str(config_path(run_spec.params_file)),
            'overrides': {k: v for k, v in vars(run_spec).items()
                          if k not in ('name', 'params_file') and v not in (None, ())},
            'planner': job.planner, 'mode': settings.runner.mode.value,
            'rate_factor': settings.runner.rate_factor,
            'stride': settings.stride, 'max_frames': settings.max_frames,
            'timeout_s': settings.runner.timeout_s, 'external_graph': settings.external_graph,
            'namespace': settings.namespace, 'resumed': bool(job.previous),
            'in_flight': settings.runner.in_flight,
            'shard': str(settings.shard) if settings.shard is not None else None,
        },
        'bags': index.describe(),
        'versions': rep.versions(),
        'recording': str(result.recording) if result.recording else None,
    }
    try:
        rep.write_json(out / rep.REPORT_JSON, report)
        rep.write_atomic(out / rep.REPORT_MD, rep.render_markdown(
            [row], settings.scoring.horizons, f'offemma-replay: {run_spec.name}',
            notes=[f'Bags: {", ".join(str(p) for p in settings.bags)}',
                   f'Mode: {settings.runner.mode.value}; frames: {summary["frames_total"]} of '
                   f'{len(index.frames)} in the bags (stride {settings.stride}).']))
        rep.write_atomic(out / rep.FRAMES_CSV,
                         rep.frames_csv(records, settings.scoring.horizons))
        plot_birdseye(records, out / 'birdseye.png', settings.birdseye_frames)
        plot_l2_over_time(records, out / 'l2_over_time.png', settings.scoring.horizons)
    except OSError as exc:
        result.status = EXIT_FAILED
        print(f'offemma-replay: error: cannot write the report in {out}: '
              f'{exc.strerror or exc}; --resume writes it from {rep.FRAMES_FILE}',
              file=sys.stderr)
    return row, report


def replay_one(settings: ReplaySettings, run_spec: RunSpec, out: Path, index: BagIndex,
               shared: SharedGraph | None = None) -> tuple[int, rep.TableRow, dict[str, Any]]:
    """Replay one configuration into `out` (on `shared`'s graph when given); returns (exit
    status, table row, report)."""
    job = prepare(settings, run_spec, out, index)
    started = time.monotonic()
    stopping: list[GraphProcess] = []
    result = run(settings, job, index, stopping, shared)
    with signals_deferred(result):
        try:
            row, report = write_report(settings, job, index, result,
                                       time.monotonic() - started)
        finally:
            for graph in stopping:
                graph.stop()
    return result.status, row, report
