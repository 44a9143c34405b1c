"""segment_node's parameters: names, defaults, descriptions, ranges and choices, ROS-free.

One table, read by the node (which declares them) and by offemma-graph (which checks a
params file and `--set segment_node:...` against it before any node starts).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from offemma_msgs_py import topics
from offemma_msgs_py.qos import INPUT_QOS_CHOICES

from .pipeline import BACKENDS, PipelineConfig

IMAGE_TRANSPORTS = ('raw', 'compressed')
#: Parameters ROS itself gives every node (or a params file's `/**` section may carry).
ROS_OWN_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})


@dataclass(frozen=True)
class Param:
    default: Any
    description: str
    range: tuple[float, float] | None = None
    choices: tuple[str, ...] = ()


_PIPELINE_DEFAULTS = PipelineConfig()


def _pipeline(name: str, description: str,
              value_range: tuple[float, float] | None = None,
              choices: tuple[str, ...] = ()) -> Param:
    """A parameter of the pipeline itself: its default is PipelineConfig's."""
    return Param(getattr(_PIPELINE_DEFAULTS, PipelineConfig.PARAMS[name]), description,
                 value_range, choices)


PARAMETERS: dict[str, Param] = {
    'image_topic': Param(topics.CAMERA_IMAGE, 'Camera topic (raw Image; with image_transport '
                         'compressed, CompressedImage on <image_topic>/compressed).'),
    'input_qos': Param('sensor_data', 'Reliability the camera subscription asks for: '
                       'sensor_data (BEST_EFFORT, matches BEST_EFFORT and RELIABLE camera '
                       'drivers) or reliable (RELIABLE publishers only).',
                       choices=INPUT_QOS_CHOICES),
    'input_timeout_s': Param(1.0, 'A camera silent this long (s) after its first frame is '
                             'lost: the status is ERROR until frames return; 0 = off.',
                             (0.0, 600.0)),
    'image_transport': Param('raw', 'raw (sensor_msgs/Image) or compressed '
                             '(sensor_msgs/CompressedImage).', choices=IMAGE_TRANSPORTS),
    'legend_file': _pipeline('legend_file',
                             'Colour legend of the labels (config/ or a path).'),
    'stage1.backend': _pipeline('stage1.backend', f'Stage-1 segmenter: {" | ".join(BACKENDS)}; '
                                'builtin is a heuristic with no trained weights.',
                                choices=tuple(BACKENDS)),
    'stage1.weights': _pipeline('stage1.weights',
                                'Checkpoint directory (segformer) or TorchScript file.'),
    'stage1.class_map': _pipeline('stage1.class_map', 'Network class id -> group table; '
                                  "'groups' for a network whose classes are the four groups."),
    'stage1.device': _pipeline('stage1.device',
                               'Torch device of a network stage 1: cpu, cuda, cuda:N.'),
    'stage1.input_width': _pipeline('stage1.input_width', 'TorchScript input width, pixels.',
                                    (16, 8192)),
    'stage1.input_height': _pipeline('stage1.input_height', 'TorchScript input height, pixels.',
                                     (16, 8192)),
    'work_width': _pipeline('work_width',
                            'Working width of stage 2 and the builtin stage 1, pixels.',
                            (16, 4096)),
    'stage2.enabled': _pipeline('stage2.enabled',
                                'Split the traversable region by colour clustering.'),
    'stage2.clusters': _pipeline('stage2.clusters', 'k of the k-means in CIE Lab.', (1, 16)),
    'stage2.sample_pixels': _pipeline('stage2.sample_pixels', 'Pixels the k-means is fitted on.',
                                      (100, 10_000_000)),
    'stage2.seed': _pipeline('stage2.seed', 'Seed of the pixel sample and the k-means++ start.',
                             (0, 2**31 - 1)),
    'overlay.alpha': _pipeline('overlay.alpha', 'Weight of the mask in the overlay.',
                               (0.0, 1.0)),
    'overlay.names': _pipeline('overlay.names',
                               'Draw label names on large regions (Set-of-Mark style).'),
    'overlay.min_region': _pipeline('overlay.min_region',
                                    'Smallest named region, fraction of the image.', (0.0, 1.0)),
    'oracle_labels_topic': Param('', 'mono8 ground-truth labels (legend ids, such as a scenario '
                                 "bag's /offemma/scenario/labels) that replace stage 1's "
                                 'classes wherever their id has a group, paired with each camera '
                                 "frame by stamp; '' = off (offemma-replay --oracle-labels)."),
    'oracle_wait_s': Param(1.0, 'How long a frame waits for its oracle labels, seconds; '
                           'without them stage 1 keeps its own classes (counted).', (0.0, 10.0)),
    'queue_size': Param(1, 'Camera frames kept for the worker, oldest first, and the image '
                        'QoS depth; 1: the newest frame only (a vehicle); offemma-replay '
                        '--in-flight K sets K so that none of its frames is dropped.', (1, 64)),
    'opencv_threads': Param(1, "OpenCV's worker threads in this process (cv2.setNumThreads); "
                            "0: OpenCV's default, one per core. With one, a 1920x1200 frame "
                            'took about 4 ms longer and 25 ms less CPU on a 2-core machine: '
                            "the graph's nodes already work in parallel.", (0, 256)),
    'diagnostics.period_s': Param(1.0, 'Period of the /diagnostics status, seconds.',
                                  (0.05, 60.0)),
    'autostart': Param(True, 'Configure and activate at start; false: the node waits '
                       'unconfigured for a lifecycle manager (ros2 lifecycle set '
                       '/segment_node configure, then activate).'),
    'warn_throttle_s': Param(5.0, 'At most one bad-frame warning in the log per this many '
                             'seconds (all are counted and reported on /diagnostics).',
                             (0.0, 3600.0)),
}



def unknown_parameters(names: Mapping[str, Any]) -> list[str]:
    """The names that are no segment_node parameter (typos), ROS's own ones allowed."""
    return sorted(name for name in names
                  if name not in PARAMETERS and name not in ROS_OWN_PARAMETERS
                  and not name.startswith('qos_overrides.'))


#: how an error names the type a parameter takes
KIND_NAMES = {bool: 'true or false', int: 'an integer', float: 'a number', str: 'a string'}


def value_problem(name: str, value: Any) -> str | None:
    """Why a value does not fit the parameter's type, range or choices (None when it does)."""
    param = PARAMETERS[name]
    kind = type(param.default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if type(value) is not kind:
        return f'{name} takes {KIND_NAMES[kind]}, got {value!r}'
    if param.choices and value not in param.choices:
        return f'{name} = {value!r} is not one of {", ".join(param.choices)}'
    if param.range is not None:
        low, high = param.range
        if not (math.isfinite(float(value)) and low <= value <= high):
            return f'{name} = {value!r} is out of range [{low:g}, {high:g}]'
    return None
