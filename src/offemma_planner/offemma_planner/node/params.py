"""The planner_node's parameter table: the planner core's PLANNER_PARAMETERS plus the
parameters only the node uses (topics it subscribes to, diagnostics, time-jump handling).

Plain Python (no ROS import) so that the launcher can check `--set` values against it;
planner_node turns each entry into a declared parameter with a ParameterDescriptor.
"""

from __future__ import annotations

from typing import Any

from offemma_planner.planning.planner_config import _CHOICES as PLANNER_CHOICES
from offemma_planner.planning.planner_config import PLANNER_PARAMETERS, ParameterSpec

#: The choices of the node-only string parameters (`ros2 param describe` lists them).
INPUT_QOS_CHOICES = ('sensor_data', 'reliable')
PATH_FRAME_CHOICES = ('odometry', 'base')

#: Parameters the node reads itself; PlannerConfig ignores them.
NODE_ONLY_PARAMETERS: list[ParameterSpec] = [
    ParameterSpec('image_topic', '/pylon_camera_node/image_raw',
                  'sensor_msgs/Image camera topic (the input with visual_prompt raw or none)',
                  None),
    ParameterSpec('autostart', True,
                  'Configure and activate at start (lifecycle); false: wait unconfigured for a '
                  'lifecycle manager (ros2 lifecycle set ... configure / activate)', None),
    ParameterSpec('camera_info_topic', '',
                  "sensor_msgs/CameraInfo topic of the camera (the plan guard's intrinsics); "
                  "'' follows the camera: <camera namespace>/camera_info", None),
    ParameterSpec('input_qos', 'sensor_data',
                  'Reliability the camera, camera_info and odometry subscriptions ask for: '
                  'sensor_data (BEST_EFFORT, matches BEST_EFFORT and RELIABLE publishers) or '
                  'reliable (only RELIABLE publishers match; no sample of a burst is lost)',
                  None),
    ParameterSpec('input_timeout_s', 1.0,
                  'An image or odometry input silent this long (s) after it came is lost: one '
                  'stop path (poses at the current pose) and an ERROR status until it returns; '
                  '0 = off', (0.0, 600.0)),
    ParameterSpec('path_frame', 'odometry',
                  "Frame of the Path and chains: odometry (the odometry's frame, e.g. odom, "
                  'the plan moved by the ego pose at the frame stamp: nav2, path followers) or '
                  'base (base_frame, relative to the vehicle at the stamp: the replay scorer)',
                  None),
    ParameterSpec('guard_map_period_s', 1.0,
                  "Seconds of the frames' stamps between two nav_msgs/OccupancyGrid of the "
                  "plan guard's traversability memory on offemma/guard/traversability (odometry "
                  'frame, transient local), each sent after the frame that updated it; 0 = off',
                  (0.0, 3600.0)),
    ParameterSpec('diagnostics.period_s', 1.0, 'Seconds between /diagnostics messages',
                  (0.1, 60.0)),
    ParameterSpec('diagnostics.warn_age_s', 1.0,
                  'An input older than this (s, wall time since the last message) is WARN',
                  (0.05, 600.0)),
    ParameterSpec('max_in_flight', 1,
                  'Frames planned at once, each on its own worker (1: the newest frame only, '
                  'the vehicle setting; K > 1 for evaluation against a model server with batch '
                  'room: up to K frames wait, oldest first, and plans may finish out of stamp '
                  'order)', (1, 256)),
    ParameterSpec('time_jump.tolerance_s', 1.0,
                  'An input stamp this far (s) behind the newest one, or /clock jumping back, '
                  'means time restarted: buffers and pending frames are dropped', (0.0, 3600.0)),
]

#: Parameters that are fixed once the node runs (subscriptions are made at start-up):
#: declared read-only, so `ros2 param set` is refused with a reason.
READ_ONLY_PARAMETERS = frozenset({'visual_prompt', 'odometry_topic', 'image_topic',
                                  'camera_info_topic', 'input_qos', 'history.buffer_s',
                                  'autostart',
                                  'diagnostics.period_s', 'max_in_flight', 'guard.file'})

#: The choices of string parameters, node-only and the planner's, by name.
CHOICES: dict[str, tuple[str, ...]] = {
    'input_qos': INPUT_QOS_CHOICES,
    'path_frame': PATH_FRAME_CHOICES,
    **PLANNER_CHOICES,
}

#: Parameters whose change needs a new backend (a model load); the others only rebuild
#: the Planner around the backend it already has.
BACKEND_PREFIXES = ('backend', 'model', 'transformers.', 'openai.', 'record.', 'recorded.',
                    'horizon.steps')


def planner_node_parameters() -> list[ParameterSpec]:
    """Every parameter planner_node declares, planner core's first."""
    return [*PLANNER_PARAMETERS, *NODE_ONLY_PARAMETERS]


def needs_new_backend(names: set[str] | frozenset[str]) -> bool:
    """Whether changing these parameters needs make_backend again."""
    return any(name == prefix or (prefix.endswith('.') and name.startswith(prefix))
               for name in names for prefix in BACKEND_PREFIXES)


def node_value_problem(name: str, value: Any) -> str | None:
    """Why a node-only value is refused (a choice it does not have), None when it fits; the
    planner's own values are PlannerConfig's to check."""
    if name in ('input_qos', 'path_frame') and value not in CHOICES[name]:
        return f'{name} = {value!r} is not one of {", ".join(CHOICES[name])}'
    return None
