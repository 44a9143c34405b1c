"""offemma-replay: replay bags through the OFF-EMMA graph and score its paths.

    offemma-replay BAG... [--config FILE] [--backend NAME] [--model M]
                   [--method zero-shot|cot|cot-sc] [--samples N] [--vp on|off]
                   [--stride K] [--max-frames K] [--mode lockstep|rate] [--rate-factor F]
                   [--out DIR] [--resume] [--external-graph] [--namespace NS] [--timeout S]
                   [--matrix FILE] [--in-flight K] [--shard I/N|auto|auto/N]
    offemma-replay --merge OUT SHARD_DIR...
    offemma-replay --suite SUITE/manifest.yaml [the same options]

Exit status: 0 done, 1 the replay failed (graph did not start), 2 bad input (bag, options;
nothing written), 130 interrupted (the frames done so far are kept and reported).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path

from offemma_msgs_py.config import DEFAULT_PARAMS_FILE, config_path, load_yaml
from offemma_planner.evaluation import report as rep
from offemma_planner.evaluation.bags import BagError, TopicSelection, bag_topics, index_bags
from offemma_planner.evaluation.scoring import ScoringConfig
from offemma_planner.evaluation.shards import parse_shard, shard_value_joined
from offemma_planner.planning.planner_config import PLANNER_PARAMETERS
from offemma_planner.replay.matrix import load_matrix, run_matrix
from offemma_planner.replay.merge import merge
from offemma_planner.replay.out_dir import check_writable
from offemma_planner.replay.session import replay_one
from offemma_planner.replay.settings import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    METHODS,
    Pacing,
    ReplaySettings,
    RunnerConfig,
    RunSpec,
    UsageError,
    vp_to_visual_prompt,
)
from offemma_planner.replay.suite import load_suite, run_suite
from offemma_segment.segment_params import PARAMETERS as SEGMENT_PARAMETERS

#: The ground-truth labels topic of offemma-scenario's case bags (--oracle-labels).
ORACLE_LABELS_TOPIC = '/offemma/scenario/labels'


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='offemma-replay',
        description='Replay RELLIS-3D (ROS1 .bag) or ROS 2 (mcap, sqlite3) bags through the '
                    'OFF-EMMA graph and score the planned paths (L2 at 1/2/3 s, failures).')
    p.add_argument('bags', nargs='*', type=Path, help='one bag or the split parts of one')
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
    p.add_argument('--mode', choices=[pacing.value for pacing in Pacing])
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
    p.add_argument('--record-jpeg-width', type=int, metavar='PX',
                   help='JPEG images in replay.mcap are scaled down to this width, aspect '
                        'kept (replay.yaml: 960; 0: full width)')
    p.add_argument('--matrix', type=Path, help='YAML of configurations, one table row each')
    p.add_argument('--in-flight', type=int, default=1, metavar='K',
                   help='lockstep: keep K frames waiting for their plans at once (the planner '
                        'plans K side by side: max_in_flight, and the transformers backend '
                        'batches them: transformers.batch_frames; the segment node keeps the K '
                        'frames: queue_size); answers and scores stay in '
                        'frame order (default 1; docs/scale.md)')
    p.add_argument('--shard', metavar='I/N',
                   help='replay the I-th (from 0) of N contiguous blocks of the frames; auto: '
                        'I and N from SLURM_ARRAY_TASK_ID/COUNT, auto/N: I from '
                        'JOB_COMPLETION_INDEX (an indexed Kubernetes Job)')
    p.add_argument('--merge', nargs='+', type=Path, metavar=('OUT', 'SHARD_DIR'),
                   help="write one report to OUT from the shards' output directories")
    p.add_argument('--suite', type=Path, metavar='MANIFEST',
                   help='replay every case of an offemma-scenario suite instead of BAG... '
                        'and score obstacle avoidance (Table 2; docs/scenarios.md)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--oracle-labels', action='store_true',
                   help="feed segment_node's stage 1 the bag's ground-truth labels "
                        f'({ORACLE_LABELS_TOPIC}, from offemma-scenario) instead of its own '
                        'classes where they name one: the plan guard then sees the obstacles '
                        'exactly')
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
    if args.in_flight < 1:
        raise UsageError('--in-flight must be at least 1')
    startup_timeout_s = _positive('--startup-timeout', args.startup_timeout,
                                  replay.get('startup_timeout_s', 180.0))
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
        runner=RunnerConfig(
            mode=_pacing(args.mode or replay.get('mode', Pacing.LOCKSTEP.value)),
            rate_factor=_positive('--rate-factor', args.rate_factor,
                                  replay.get('rate_factor', 1.0)),
            timeout_s=_positive('--timeout', args.timeout, replay.get('timeout_s', 60.0)),
            lookahead_s=_positive('replay.lookahead_s', None, replay.get('lookahead_s', 0.1),
                                  zero_ok=True),
            discovery_timeout_s=startup_timeout_s, namespace=args.namespace,
            in_flight=args.in_flight, segment_queue=_segment_queue(args),
            oracle_labels_topic=ORACLE_LABELS_TOPIC if args.oracle_labels else ''),
        startup_timeout_s=startup_timeout_s,
        stride=args.stride, max_frames=args.max_frames, resume=args.resume,
        external_graph=args.external_graph,
        record_images=args.record_images or replay.get('record_images', 'jpeg'),
        record_jpeg_width=_jpeg_width(args.record_jpeg_width,
                                      replay.get('record_jpeg_width', 960)),
        mount={k: float(v) for k, v in (defaults.get('camera_mount') or {}).items()},
        birdseye_frames=int(plots.get('birdseye_frames', 6)),
        overlay_frames=int(plots.get('overlay_frames', 4)),
        progress=not args.no_progress,
        shard=parse_shard(args.shard, os.environ) if args.shard else None)


#: planner_node's history.wait_s with frames in flight (its largest value).
IN_FLIGHT_HISTORY_WAIT_S = 10.0
#: segment_node's largest queue_size (its declared range); beyond it frames wait as at K = 1.
MAX_SEGMENT_QUEUE = int((SEGMENT_PARAMETERS['queue_size'].range or (1, 1))[1])
#: transformers.batch_frames' largest value (its declared range).
MAX_BATCH_FRAMES = int(next(spec.range[1] for spec in PLANNER_PARAMETERS
                            if spec.name == 'transformers.batch_frames' and spec.range))


def _user_set(args: argparse.Namespace, name: str) -> bool:
    """Whether --set gives NODE:NAME (e.g. 'planner_node:history.wait_s') itself."""
    return any(item.startswith(f'{name}=') for item in args.sets)


def _segment_queue(args: argparse.Namespace) -> int:
    """The frames the segment node keeps for the replay: K with --in-flight K on a graph the
    replay starts (unless --set says otherwise), else its default, the newest only."""
    if args.in_flight == 1 or args.external_graph or _user_set(args, 'segment_node:queue_size'):
        return 1
    return min(args.in_flight, MAX_SEGMENT_QUEUE)


def _lockstep_sets(args: argparse.Namespace, settings: ReplaySettings) -> tuple[str, ...]:
    """What a lockstep replay sets on the graph it starts: its odometry always runs ahead of
    each frame, so the planner waits for the sample past the frame's stamp and interpolates
    there. The vehicle's default (plan on odometry within 0.1 s of the stamp) would plan a
    frame that overtakes the end of a burst on the last sample it holds, and a replay's
    first frames, which follow history.buffer_s of odometry, would score differently from
    run to run."""
    if settings.runner.mode is not Pacing.LOCKSTEP or args.external_graph \
            or _user_set(args, 'planner_node:history.wait_past_stamp'):
        return ()
    return ('planner_node:history.wait_past_stamp=true',)


#: What the replay's own graph is given (issue 24): the Path relative to the vehicle (the
#: scorer's frame), every odometry sample of a burst (reliable), no stop path when a
#: lockstep replay sends no frame while one is planned.
REPLAY_GRAPH_SETS = ('planner_node:path_frame=base', 'planner_node:input_qos=reliable',
                     'planner_node:input_timeout_s=0.0', 'segment_node:input_qos=reliable')


def _replay_graph_sets(args: argparse.Namespace) -> tuple[str, ...]:
    return () if args.external_graph else tuple(
        item for item in REPLAY_GRAPH_SETS if not _user_set(args, item.split('=')[0]))


def _in_flight_sets(args: argparse.Namespace, settings: ReplaySettings) -> tuple[str, ...]:
    """The settings --in-flight K needs (a graph the replay starts plans K at once, and its
    segment node keeps the K frames sent ahead)."""
    if args.in_flight == 1:
        return ()
    if settings.runner.mode is not Pacing.LOCKSTEP:
        raise UsageError('--in-flight applies to --mode lockstep')
    if args.external_graph:
        print(f'offemma-replay: warning: --in-flight {args.in_flight} with --external-graph: '
              'the running graph plans as many frames at once as its own max_in_flight says',
              file=sys.stderr)
        return ()
    own = [f'planner_node:max_in_flight={args.in_flight}']
    if settings.runner.segment_queue > 1:
        own.append(f'segment_node:queue_size={settings.runner.segment_queue}')
    if not _user_set(args, 'planner_node:history.wait_s'):
        # frames sent ahead travel beside their odometry: let each wait for it (the replay
        # has sent it before the frame), rather than skip a frame whose odometry is late
        own.append(f'planner_node:history.wait_s={IN_FLIGHT_HISTORY_WAIT_S}')
    if not _user_set(args, 'planner_node:transformers.batch_frames'):
        # the in-process transformers backend then runs the K frames' chains in one generate
        # call (other backends ignore it); a batched frame's chains are not its solo chains
        # text for text (docs/scale.md)
        own.append('planner_node:transformers.batch_frames='
                   f'{min(args.in_flight, MAX_BATCH_FRAMES)}')
    return tuple(own)


def _merge(args: argparse.Namespace, settings: ReplaySettings) -> int:
    """--merge OUT SHARD_DIR...: one report from the shards; prints its table."""
    if len(args.merge) < 2:
        raise UsageError('--merge takes OUT and at least one SHARD_DIR')
    out, shard_dirs = args.merge[0], args.merge[1:]
    report = merge(out, shard_dirs, settings)
    row = rep.TableRow(name=out.name, method=report['method'],
                       visual_prompt=str(report['visual_prompt']), backend=report['backend'],
                       model=report['model'], summary=report)
    print(rep.table1([row], tuple(report['scoring']['horizons'])))
    print(f'offemma-replay: merged {len(shard_dirs)} shard(s): {report["frames_total"]} frames '
          f'({report["frames_scored"]} scored, {report["failures"]} failed); report in {out}')
    return EXIT_OK


def _positive(option: str, given: float | None, configured: object, *,
              zero_ok: bool = False) -> float:
    """An option's value, else the replay config's, as a finite number > 0 (>= 0 with
    zero_ok): 0 is a value, not "unset", and a negative timeout or rate is refused."""
    value = given if given is not None else configured
    unit = 'times real time' if option == '--rate-factor' else 'seconds'
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise UsageError(f'{option} must be a number of {unit}, got {value!r}') from None
    if not math.isfinite(number) or number < 0 or (number == 0 and not zero_ok):
        least = 'at least 0' if zero_ok else 'more than 0'
        raise UsageError(f'{option} must be {least} {unit}, got {value!r}')
    return number


def _jpeg_width(given: int | None, configured: object) -> int:
    """--record-jpeg-width, else the replay config's, as a whole number of pixels >= 0."""
    value = given if given is not None else configured
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise UsageError(f'--record-jpeg-width must be a whole number of pixels >= 0 '
                         f'(0: full width), got {value!r}')
    return value


def _pacing(name: str) -> Pacing:
    try:
        return Pacing(name)
    except ValueError:
        raise UsageError(f'replay mode {name!r} is not one of '
                         f'{", ".join(p.value for p in Pacing)}') from None


def _interrupt_on_sigterm(signum: int, frame: object) -> None:
    """SIGTERM (a CI timeout, `kill`) ends the replay the way Ctrl-C does: the frames done are
    kept and reported, and the graph it started is stopped, not orphaned."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(shard_value_joined(sys.argv[1:] if argv is None else argv))
    if args.merge and (args.bags or args.suite is not None):
        parser.error('--merge OUT SHARD_DIR... takes no BAG or --suite')
    if not args.bags and not args.merge and args.suite is None:
        parser.error('give BAG..., --suite or --merge')
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt_on_sigterm)
    os.environ.setdefault('HF_HUB_OFFLINE', '1')
    try:
        settings = _settings(args)
        if args.merge:
            return _merge(args, settings)
        config_path(args.config)
        sets = tuple(args.sets)
        if args.oracle_labels:
            sets += (f'segment_node:oracle_labels_topic={ORACLE_LABELS_TOPIC}',)
            missing = [str(p) for p in settings.bags
                       if ORACLE_LABELS_TOPIC not in bag_topics([p])]
            if missing:
                raise UsageError(f'--oracle-labels: {", ".join(missing)} has no '
                                 f'{ORACLE_LABELS_TOPIC} (build scenario bags with '
                                 'offemma-scenario)')
        base = RunSpec(params_file=args.config, method=args.method, samples=args.samples,
                       visual_prompt=vp_to_visual_prompt(args.vp, args.config),
                       backend=args.backend, model=args.model,
                       sets=(*sets, *_replay_graph_sets(args),
                             *_lockstep_sets(args, settings), *_in_flight_sets(args, settings)))
        rows = load_matrix(args.matrix, base) if args.matrix else None
        for spec in rows or [base]:
            spec.planner_params(settings.namespace)   # a bad --set fails before any row runs
        if args.external_graph and (args.backend or args.model or args.method or args.samples
                                    or args.vp or args.sets or args.matrix):
            print('offemma-replay: warning: with --external-graph the running graph keeps its '
                  'own parameters; the report takes method, backend and model from its '
                  'reasoning records', file=sys.stderr)
        if args.suite is not None and args.bags:
            raise UsageError('give BAG... or --suite, not both')
        if args.suite is not None and settings.shard is not None:
            raise UsageError('--suite with --shard would score each case on part of its '
                             'frames; replay the suite whole (its cases are short) or shard '
                             'the suite by building one suite per shard')
        if args.suite is not None:
            check_writable(settings.out)
        suite = load_suite(args.suite, settings) if args.suite is not None else None
        if suite is None:
            index = index_bags(settings.bags, settings.topics)
            if not index.frames:
                raise UsageError('no frames')
            for line in index.warnings():
                print(f'offemma-replay: warning: {line}', file=sys.stderr)
    except (BagError, UsageError, FileNotFoundError, ValueError) as exc:
        print(f'offemma-replay: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    try:
        if suite is not None:
            return run_suite(settings, rows or [replace(base, name=settings.out.name)], suite,
                             matrix=rows is not None)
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
