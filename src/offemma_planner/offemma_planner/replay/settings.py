"""What offemma-replay's command line and its matrix share, ROS-free: the run specs, the
settings, the pacing, the exit codes and the --vp mapping.

cli and matrix import this module; the replay itself (session) reads the settings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from offemma_msgs_py import topics as topic_names
from offemma_msgs_py.config import DEFAULT_PARAMS_FILE, config_path, load_node_params
from offemma_planner.core.errors import UsageError
from offemma_planner.evaluation.bags import TopicSelection
from offemma_planner.evaluation.scoring import ScoringConfig
from offemma_planner.evaluation.shards import Shard
from offemma_planner.launcher import graph as launcher
from offemma_planner.planning.planner_config import METHODS

__all__ = ['EXIT_FAILED', 'EXIT_INTERRUPTED', 'EXIT_OK', 'EXIT_USAGE', 'METHODS', 'RUN_FILE',
           'Pacing', 'ReplaySettings', 'RunSpec', 'RunnerConfig', 'UsageError',
           'vp_to_visual_prompt']

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
#: The file in an output directory that says which bags and run it holds (for --resume).
RUN_FILE = 'run.json'


class Pacing(str, Enum):
    """How frames are fed: lockstep waits for each answer; rate follows the bag's clock."""

    LOCKSTEP = 'lockstep'
    RATE = 'rate'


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
        code (params file, --backend, then the sets); a bad name or value is a UsageError,
        for segment_node's (resolved and checked too, not returned) as well as the planner's."""
        try:
            sets = [launcher.parse_set(item) for item in self.planner_sets()]
            params_file = config_path(self.params_file)
            launcher.build_node_params('segment_node', params_file, namespace, sets=sets)
            return launcher.build_node_params('planner_node', params_file,
                                              namespace, sets=sets, backend=self.backend)
        except (UsageError, FileNotFoundError) as exc:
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


@dataclass(frozen=True)
class RunnerConfig:
    """How the runner feeds frames and waits for the graph's answers."""

    mode: Pacing = Pacing.LOCKSTEP
    rate_factor: float = 1.0
    timeout_s: float = 60.0
    lookahead_s: float = 0.1
    path_grace_s: float = 1.0
    discovery_timeout_s: float = 60.0
    odometry_confirm_s: float = 10.0   # how long to wait for the graph to report odometry
    namespace: str = ''
    in_flight: int = 1                 # lockstep: frames waiting for their answers at once
    # frames the segment node keeps for its worker (its queue_size): with fewer than
    # in_flight, each frame waits until the segment node has passed the one before it on
    segment_queue: int = 1
    # a segment node takes the camera (the graph the replay started gives the planner its
    # output): the first frame waits for its report that its camera reader has matched the
    # replay's writer; an external graph's segment node is known by its outputs' publishers
    segment_node: bool = False
    prefetch_frames: int = 16          # frames read from the bag ahead of the loop
    # odometry sent before the first frame: the planner keeps history.buffer_s of it at most
    odometry_lead_s: float = 30.0
    oracle_labels_topic: str = ''      # a bag topic published with each frame (--oracle-labels)
    # the segment node's outputs the replay records (and waits on with frames in flight): the
    # visual prompt the planner is given and the labels; not the other colour image
    segmentation_topics: tuple[str, ...] = (topic_names.SEGMENTATION_OVERLAY,
                                            topic_names.SEGMENTATION_LABELS)


@dataclass
class ReplaySettings:
    """How to replay (shared by every row of a matrix)."""

    bags: list[Path]
    out: Path
    topics: TopicSelection = field(default_factory=TopicSelection)
    scoring: ScoringConfig = field(default_factory=ScoringConfig)
    runner: RunnerConfig = field(default_factory=RunnerConfig)
    startup_timeout_s: float = 180.0
    stride: int = 1
    max_frames: int | None = None
    resume: bool = False
    external_graph: bool = False
    record_images: str = 'jpeg'
    record_jpeg_width: int = 960       # replay.mcap JPEGs at most this wide (0: full width)
    mount: dict[str, float] = field(default_factory=dict)
    birdseye_frames: int = 6
    overlay_frames: int = 4
    progress: bool = True
    shard: Shard | None = None         # replay only this block of the selected frames

    @property
    def namespace(self) -> str:
        """The graph's namespace (the runner's)."""
        return self.runner.namespace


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
