"""offemma-replay: replay bags through the OFF-EMMA graph and score its paths.

    offemma-replay BAG... [--config FILE] [--backend NAME] [--model M]
                   [--method zero-shot|cot|cot-sc] [--samples N] [--vp on|off]
                   [--stride K] [--max-frames K] [--mode lockstep|rate] [--rate-factor F]
                   [--out DIR] [--resume] [--external-graph] [--namespace NS] [--timeout S]
                   [--matrix FILE]

Exit status: 0 done, 1 the replay failed (graph did not start), 2 bad input (bag, options;
nothing written), 130 interrupted (the frames done so far are kept and reported).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from offemma_msgs_py.config import DEFAULT_PARAMS_FILE, config_path, load_node_params, load_yaml

from .. import graph as launcher
from ..camera import CameraModel
from . import report as rep
from .bags import (
    BagError,
    BagIndex,
    TopicSelection,
    camera_info_field,
    index_bags,
    select_frames,
)
from .scoring import ScoringConfig, aggregate, ego_ground_truth, is_parse_failure, score_frame

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
METHODS = ('zero-shot', 'cot', 'cot-sc')
RUN_FILE = 'run.json'


class UsageError(Exception):
    """Bad options or inputs: reported in one line, nothing written."""


@dataclass(frozen=True)
class RunSpec:
    """One configuration to replay: what the graph is asked to run."""

    name: str = 'run'
    params_file: str = DEFAULT_PARAMS_FILE
    method: str | None = None
    samples: int | None = None
    visual_prompt: str | None = None
    backend: str | None = None
    model: str | None = None
    sets: tuple[str, ...] = ()

    def planner_sets(self) -> list[str]:
        """This run's options as offemma-graph `--set NODE:NAME=VALUE` items."""
        own = [f'planner_node:{key}={value}' for key, value in (
            ('method', self.method), ('samples', self.samples),
            ('visual_prompt', self.visual_prompt), ('model', self.model)) if value is not None]
        return [*own, *self.sets]

    def planner_params(self, namespace: str = '') -> dict[str, Any]:
        """The planner parameters the graph starts with, resolved by offemma-graph's own
        code (params file, --backend, then the sets); a bad name or value is a UsageError."""
        try:
            sets = [launcher.parse_set(item) for item in self.planner_sets()]
            return launcher.build_node_params('planner_node', config_path(self.params_file),
                                              namespace, sets=sets, backend=self.backend)
        except (launcher.UsageError, FileNotFoundError) as exc:
            raise UsageError(f'{self.name}: {exc}') from exc

    def graph_args(self, namespace: str) -> list[str]:
        args = ['--params', str(config_path(self.params_file)), '--use-sim-time']
        if namespace:
            args += ['--namespace', namespace]
        if self.backend:
            args += ['--backend', self.backend]
        for item in self.planner_sets():
            args += ['--set', item]
        if self.planner_params(namespace).get('visual_prompt') in ('raw', 'none'):
            args.append('--no-segment')
        return args


@dataclass
class ReplaySettings:
    """How to replay (shared by every row of a matrix)."""

    bags: list[Path]
    out: Path
    topics: TopicSelection = field(default_factory=TopicSelection)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    mode: str = 'lockstep'
    rate_factor: float = 1.0
    timeout_s: float = 60.0
    lookahead_s: float = 0.1
    startup_timeout_s: float = 180.0
    stride: int = 1
    max_frames: int | None = None
    resume: bool = False
    external_graph: bool = False
    namespace: str = ''
    record_images: str = 'jpeg'
    mount: dict[str, float] = field(default_factory=dict)
    birdseye_frames: int = 6
    overlay_frames: int = 4
    progress: bool = True


def vp_to_visual_prompt(vp: str | None, params_file: str) -> str | None:
    """--vp on: the params file's overlay/mask (overlay if it says raw/none); off: raw."""
    if vp is None:
        return None
    if vp == 'off':
        return 'raw'
    if vp != 'on':
        raise UsageError(f'--vp takes on or off, not {vp!r}')
    configured = load_node_params('planner_node', params_file).get('visual_prompt', 'overlay')
    return configured if configured in ('overlay', 'mask') else 'overlay'


def _check_out(settings: ReplaySettings, out: Path, run: RunSpec, index: BagIndex
               ) -> dict[str, Any]:
    """Refuse to mix runs: an out dir with frames needs --resume and the same bags and run."""
    run_fields: dict[str, Any] = {k: v for k, v in vars(run).items() if k != 'name'}
    run_fields['sets'] = list(run.sets)
    identity: dict[str, Any] = {'bags': [str(p.resolve()) for p in settings.bags],
                'run': run_fields,
                'stride': settings.stride, 'topics': vars(settings.topics).copy(),
                'frames_in_bags': len(index.frames)}
    frames_file = out / rep.FRAMES_FILE
    if frames_file.exists() and not settings.resume:
        raise UsageError(f'{out} already holds a replay ({rep.FRAMES_FILE}); use --resume to '
                         'continue it or another --out')
    if settings.resume and (out / RUN_FILE).exists():
        previous = json.loads((out / RUN_FILE).read_text(encoding='utf-8'))
        if previous.get('identity') != identity:
            raise UsageError(f'{out}: --resume with other bags or settings than the run it '
                             f'holds ({out / RUN_FILE})')
    return identity


def _frame_record(outcome: Any, index: BagIndex, run_info: dict[str, Any],
                  scoring: ScoringConfig, t_first: float) -> dict[str, Any]:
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
    }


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


def replay_one(settings: ReplaySettings, run: RunSpec, out: Path, index: BagIndex
               ) -> tuple[int, rep.TableRow, dict[str, Any]]:
    """Replay one configuration into `out`; returns (exit status, table row, report)."""
    from .plots import plot_birdseye, plot_l2_over_time, save_camera_overlay
    from .recorder import McapRecorder
    from .runner import (
        GraphProcess,
        ReplayError,
        ReplayNode,
        RunnerConfig,
        run_frames,
        use_graph_transport,
    )

    identity = _check_out(settings, out, run, index)
    planner = run.planner_params(settings.namespace)
    selected = select_frames(index.frames, settings.stride, settings.max_frames)
    out.mkdir(parents=True, exist_ok=True)
    frames_path = out / rep.FRAMES_FILE
    previous = rep.read_frames(frames_path, repair=True) if settings.resume else []
    done = {int(r['index']) for r in previous}
    rep.write_json(out / RUN_FILE, {'identity': identity, 'name': run.name,
                                    'started': time.strftime('%Y-%m-%dT%H:%M:%SZ',
                                                             time.gmtime())})
    todo = [f for f in selected if f.index not in done]
    overlay_every = max(1, len(selected) // max(settings.overlay_frames, 1))
    keep_rgb = {f.index for i, f in enumerate(selected) if i % overlay_every == 0}
    keep_rgb = set(sorted(keep_rgb)[:settings.overlay_frames])
    info = index.camera_info
    if info is not None:
        camera = CameraModel.from_mount(settings.mount).with_intrinsics(
            camera_info_field(info, 'k'), int(info.width), int(info.height))
    else:
        camera = CameraModel.from_mount(settings.mount)
    t_first = index.frames[0].stamp
    run_info = {'backend': planner.get('backend'), 'model': planner.get('model'),
                'method': planner.get('method'), 'samples': planner.get('samples')}
    status = EXIT_OK
    interrupted = False
    error: str | None = None
    started = time.monotonic()
    replay_s = 0.0
    new_records: list[dict[str, Any]] = []
    part = 0 if not (out / 'replay.mcap').exists() else 1 + len(list(out.glob('replay.part*')))
    mcap_path = out / ('replay.mcap' if part == 0 else f'replay.part{part}.mcap')
    graph: GraphProcess | None = None
    node: ReplayNode | None = None
    recorder = None
    progress = None
    try:
        if todo:
            use_graph_transport()
            recorder = McapRecorder(mcap_path, settings.record_images) \
                if settings.record_images != 'off' else None
            if not settings.external_graph:
                graph = GraphProcess(run.graph_args(settings.namespace), out / 'graph.log')
                graph.start()
                graph.wait_ready(settings.startup_timeout_s)
            config = RunnerConfig(mode=settings.mode, rate_factor=settings.rate_factor,
                                  timeout_s=settings.timeout_s,
                                  lookahead_s=settings.lookahead_s,
                                  discovery_timeout_s=settings.startup_timeout_s,
                                  namespace=settings.namespace)
            node = ReplayNode(config, recorder)
            if graph is not None:
                node.abort_check = graph.death
            node.wait_for_graph(settings.startup_timeout_s)
            from tqdm import tqdm

            progress = tqdm(total=len(selected), initial=len(selected) - len(todo),
                            unit='frame', desc=run.name, disable=not settings.progress,
                            file=sys.stderr, dynamic_ncols=True)
            log = rep.FrameLog(frames_path)
            ok_l2: list[float] = [r['l2_avg'] for r in previous
                                  if r.get('status') == 'ok' and r.get('l2_avg') is not None]
            failed = sum(r.get('status') == 'failure' for r in previous)

            def on_outcome(outcome: Any) -> None:
                nonlocal failed
                record = _frame_record(outcome, index, run_info, settings.scoring, t_first)
                log.append(record)
                new_records.append(record)
                if record['status'] == 'ok' and record['l2_avg'] is not None:
                    ok_l2.append(record['l2_avg'])
                failed += record['status'] == 'failure'
                if outcome.rgb is not None:
                    save_camera_overlay(outcome.rgb, camera, record,
                                        out / f'camera_{record["index"]:05d}.png')
                progress.set_postfix(L2avg=f'{np.mean(ok_l2):.2f}m' if ok_l2 else '-',
                                     fail=failed, refresh=False)
                progress.update(1)

            loop_started = time.monotonic()
            try:
                run_frames(node, index, selected, done=done, config=config,
                           on_outcome=on_outcome, keep_rgb=keep_rgb)
            finally:
                replay_s = time.monotonic() - loop_started
                log.close()
    except KeyboardInterrupt:
        interrupted = True
        status = EXIT_INTERRUPTED
    except ReplayError as exc:
        error = str(exc)
        status = EXIT_FAILED
        print(f'offemma-replay: error: {exc}', file=sys.stderr)
    finally:
        if progress is not None:
            progress.close()
        if node is not None:
            node.close()
        if graph is not None:
            graph.stop()
        mcap_written = recorder.close() if recorder is not None else None
    wall = time.monotonic() - started
    records = sorted({int(r['index']): r for r in
                      rep.read_frames(frames_path)}.values(), key=lambda r: r['index'])
    summary = aggregate(records, settings.scoring)
    row = row_of(run.name, records, summary, planner)
    report = {
        **summary,
        'frames_selected': len(selected),
        'frames_this_run': len(new_records),
        'wall_s': wall,
        'replay_s': replay_s,
        'throughput_fps': len(new_records) / replay_s if new_records and replay_s > 0 else None,
        'interrupted': interrupted,
        'error': error,
        'backend': row.backend, 'model': row.model, 'method': row.method,
        'visual_prompt': row.visual_prompt,
        'l2_definition': 'point error at t (main); l2_mean_*: mean of the plan-step errors '
                         'in (0, t] (ST-P3 / OpenEMMA style)',
        'configuration': {
            'name': run.name, 'params_file': str(config_path(run.params_file)),
            'overrides': {k: v for k, v in vars(run).items()
                          if k not in ('name', 'params_file') and v not in (None, ())},
            'planner': planner, 'mode': settings.mode, 'rate_factor': settings.rate_factor,
            'stride': settings.stride, 'max_frames': settings.max_frames,
            'timeout_s': settings.timeout_s, 'external_graph': settings.external_graph,
            'namespace': settings.namespace, 'resumed': bool(previous),
        },
        'bags': index.describe(),
        'versions': rep.versions(),
        'recording': str(mcap_written) if mcap_written else None,
    }
    rep.write_json(out / rep.REPORT_JSON, report)
    rep.write_atomic(out / rep.REPORT_MD, rep.render_markdown(
        [row], settings.scoring.horizons, f'offemma-replay: {run.name}',
        notes=[f'Bags: {", ".join(str(p) for p in settings.bags)}',
               f'Mode: {settings.mode}; frames: {summary["frames_total"]} of '
               f'{len(index.frames)} in the bags (stride {settings.stride}).']))
    rep.write_atomic(out / rep.FRAMES_CSV, rep.frames_csv(records, settings.scoring.horizons))
    plot_birdseye(records, out / 'birdseye.png', settings.birdseye_frames)
    plot_l2_over_time(records, out / 'l2_over_time.png', settings.scoring.horizons)
    return status, row, report


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='offemma-replay',
        description='Replay RELLIS-3D (ROS1 .bag) or ROS 2 (mcap, sqlite3) bags through the '
                    'OFF-EMMA graph and score the planned paths (L2 at 1/2/3 s, failures).')
    p.add_argument('bags', nargs='+', type=Path, help='one bag or the split parts of one')
    p.add_argument('--config', default=DEFAULT_PARAMS_FILE,
                   help='graph params file (default config/offemma.params.yaml)')
    p.add_argument('--replay-config', default='replay.yaml',
                   help='replay defaults (default config/replay.yaml)')
    p.add_argument('--backend', help='planner backend (kinematic, transformers, openai, ...)')
    p.add_argument('--model', help='model name or local path')
    p.add_argument('--method', choices=METHODS)
    p.add_argument('--samples', type=int, help='COT-SC chains N')
    p.add_argument('--vp', choices=('on', 'off'),
                   help='visual prompt: on = segmentation overlay, off = the raw image')
    p.add_argument('--set', dest='sets', action='append', default=[],
                   metavar='NODE:NAME=VALUE', help='any other node parameter (repeatable)')
    p.add_argument('--stride', type=int, default=1, help='replay every K-th frame')
    p.add_argument('--max-frames', type=int, help='at most K frames')
    p.add_argument('--mode', choices=('lockstep', 'rate'))
    p.add_argument('--rate-factor', type=float, help='rate mode: bag time x F real time')
    p.add_argument('--out', type=Path, default=Path('out/replay'), help='output directory')
    p.add_argument('--resume', action='store_true',
                   help='continue the replay in --out after the frames already done')
    p.add_argument('--external-graph', action='store_true',
                   help='use a graph that is already running (started with --use-sim-time)')
    p.add_argument('--namespace', default='', help='namespace of the graph')
    p.add_argument('--timeout', type=float, help='seconds to wait for a frame (lockstep)')
    p.add_argument('--startup-timeout', type=float, help='seconds for the graph to start')
    p.add_argument('--camera-topic')
    p.add_argument('--camera-info-topic')
    p.add_argument('--odometry-topic')
    p.add_argument('--failure-l2', type=float, help='failure threshold on average L2, m')
    p.add_argument('--record-images', choices=('jpeg', 'raw', 'none', 'off'),
                   help='images in replay.mcap (off: no replay.mcap at all)')
    p.add_argument('--matrix', type=Path, help='YAML of configurations, one table row each')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def _settings(args: argparse.Namespace) -> ReplaySettings:
    try:
        defaults = load_yaml(args.replay_config) or {}
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    topics = defaults.get('topics', {})
    scoring = defaults.get('scoring', {})
    replay = defaults.get('replay', {})
    plots = defaults.get('plots', {})
    if args.stride < 1 or (args.max_frames is not None and args.max_frames < 1):
        raise UsageError('--stride and --max-frames must be at least 1')
    if args.samples is not None and args.samples < 1:
        raise UsageError('--samples must be at least 1')
    return ReplaySettings(
        bags=list(args.bags), out=args.out,
        topics=TopicSelection(
            camera=args.camera_topic or topics.get('camera', TopicSelection.camera),
            camera_info=args.camera_info_topic or topics.get('camera_info',
                                                             TopicSelection.camera_info),
            odometry=args.odometry_topic or topics.get('odometry', TopicSelection.odometry)),
        scoring=ScoringConfig(
            horizons=tuple(float(h) for h in scoring.get('horizons_s', (1.0, 2.0, 3.0))),
            failure_l2_m=float(args.failure_l2 if args.failure_l2 is not None
                               else scoring.get('failure_l2_m', 10.0))),
        mode=args.mode or replay.get('mode', 'lockstep'),
        rate_factor=float(args.rate_factor or replay.get('rate_factor', 1.0)),
        timeout_s=float(args.timeout or replay.get('timeout_s', 60.0)),
        lookahead_s=float(replay.get('lookahead_s', 0.1)),
        startup_timeout_s=float(args.startup_timeout or replay.get('startup_timeout_s', 180)),
        stride=args.stride, max_frames=args.max_frames, resume=args.resume,
        external_graph=args.external_graph, namespace=args.namespace,
        record_images=args.record_images or replay.get('record_images', 'jpeg'),
        mount={k: float(v) for k, v in (defaults.get('camera_mount') or {}).items()},
        birdseye_frames=int(plots.get('birdseye_frames', 6)),
        overlay_frames=int(plots.get('overlay_frames', 4)),
        progress=not args.no_progress)


def _interrupt_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM (a CI timeout, `kill`) ends the replay the way Ctrl-C does: the frames done are
    kept and reported, and the graph it started is stopped, not orphaned."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    os.environ.setdefault('HF_HUB_OFFLINE', '1')
    from .matrix import load_matrix, run_matrix

    try:
        settings = _settings(args)
        config_path(args.config)
        base = RunSpec(params_file=args.config, method=args.method, samples=args.samples,
                       visual_prompt=vp_to_visual_prompt(args.vp, args.config),
                       backend=args.backend, model=args.model, sets=tuple(args.sets))
        rows = load_matrix(args.matrix, base) if args.matrix else None
        for spec in rows or [base]:
            spec.planner_params(settings.namespace)   # a bad --set fails before any row runs
        if args.external_graph and (args.backend or args.model or args.method or args.samples
                                    or args.vp or args.sets or args.matrix):
            print('offemma-replay: warning: with --external-graph the running graph keeps its '
                  'own parameters; the report takes method, backend and model from its '
                  'reasoning records', file=sys.stderr)
        index = index_bags(settings.bags, settings.topics)
        if not index.frames:
            raise UsageError('no frames')
    except (BagError, UsageError, FileNotFoundError, ValueError) as exc:
        print(f'offemma-replay: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    try:
        if rows is not None:
            return run_matrix(settings, rows, index)
        status, row, report = replay_one(settings, replace(base, name=settings.out.name),
                                         settings.out, index)
    except UsageError as exc:
        print(f'offemma-replay: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    print(rep.table1([row], settings.scoring.horizons))
    fps = report.get('throughput_fps')
    print(f'offemma-replay: {report["frames_total"]} frames ({report["frames_scored"]} scored, '
          f'{report["failures"]} failed, {report["frames_no_gt"]} without 3 s of ground truth)'
          f'{f", {fps:.2f} frames/s" if fps else ""}; backend {row.backend}; report in '
          f'{settings.out}')
    return status


if __name__ == '__main__':
    sys.exit(main())
