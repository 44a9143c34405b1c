"""The planner_node's parameter table: the planner core's PLANNER_PARAMETERS plus the
parameters only the node uses (topics it subscribes to, diagnostics, time-jump handling).

Plain Python (no ROS import) so that the launcher can check `--set` values against it;
planner_node turns each entry into a declared parameter with a ParameterDescriptor.
"""

from __future__ import annotations

from offemma_planner.planning.planner_config import PLANNER_PARAMETERS, ParameterSpec

#: Parameters the node reads itself; PlannerConfig ignores them.
NODE_ONLY_PARAMETERS: list[ParameterSpec] = [
    ParameterSpec('image_topic', '/pylon_camera_node/image_raw',
                  'sensor_msgs/Image camera topic (the input with visual_prompt raw or none)',
                  None),
    ParameterSpec('diagnostics.period_s', 1.0, 'Seconds between /diagnostics messages',
                  (0.1, 60.0)),
    ParameterSpec('diagnostics.warn_age_s', 1.0,
                  'An input older than this (s, wall time since the last message) is WARN',
                  (0.05, 600.0)),
    ParameterSpec('diagnostics.stale_age_s', 3.0,
                  'An input silent for this long (s) is STALE', (0.1, 3600.0)),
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
                                  'history.buffer_s', 'diagnostics.period_s', 'max_in_flight',
                                  'guard.file'})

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
