"""The OFF-EMMA graph on a Jazzy install: segment_node and planner_node.

    ros2 launch offemma_planner offemma.launch.py [namespace:=NS] [params_file:=FILE]
        [use_sim_time:=true] [start_segment:=false] [visual_prompt:=overlay|mask|raw|none]
        [backend:=NAME] [camera_topic:=TOPIC] [camera_info_topic:=TOPIC]
        [odometry_topic:=TOPIC] [log_level:=info] [autostart:=true|false]
        [dds_profile:=auto|shm|udp|none|PATH]

The parameters are resolved per node the way offemma-graph does it (params-file section,
including a namespaced `/NS/node` one, then backend/visual_prompt/use_sim_time), because a
plain `planner_node:` section does not apply to `/NS/planner_node` in ROS 2.

As with offemma-graph, a node that exits on its own (it could not start, it crashed, it was
killed) ends the whole launch, with an error line naming the node and its status and a
non-zero exit status: half a graph would otherwise run on, waiting for input nobody sends.
"""

import os

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    OpaqueFunction,
    RegisterEventHandler,
    TimerAction,
)
from launch.event_handlers import OnProcessExit
from launch.logging import get_logger
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from offemma_msgs_py import topics
from offemma_msgs_py.config import config_path
from offemma_planner.launcher.node_arguments import build_node_params
from offemma_planner.launcher.transport import check_dds_profile, vehicle_transport_environment
from offemma_planner.node.params import planner_node_parameters

ARGUMENTS = {
    'namespace': ('', 'namespace of both nodes'),
    'params_file': ('offemma.params.yaml', 'ROS 2 params file (path or name in config/)'),
    'use_sim_time': ('false', 'follow /clock (true for offemma-replay --external-graph)'),
    'start_segment': ('true', 'start segment_node (false for visual_prompt raw or none)'),
    'visual_prompt': ('', 'planner input: overlay, mask, raw or none (default: params file)'),
    'backend': ('', 'planner backend override (kinematic, transformers, openai, recorded)'),
    'camera_topic': (topics.CAMERA_IMAGE, 'camera image topic (compressed: <topic>/compressed)'),
    'camera_info_topic': ('', "camera_info topic ('': <camera namespace>/camera_info)"),
    'odometry_topic': (topics.ODOMETRY, 'odometry topic'),
    'log_level': ('info', 'log level of both nodes'),
    'autostart': ('true', 'configure and activate the lifecycle nodes (false: a lifecycle '
                  'manager does)'),
    'dds_profile': ('auto', 'Fast DDS profile unless FASTRTPS_DEFAULT_PROFILES_FILE is set: '
                    'auto (shm with LOCALHOST discovery, else udp), shm, udp, none or a path'),
}

#: The visual prompts segment_node publishes; raw and none read the camera directly.
SEGMENTED_PROMPTS = ('overlay', 'mask')
DEFAULT_VISUAL_PROMPT = next(spec.default for spec in planner_node_parameters()
                             if spec.name == 'visual_prompt')


#: Seconds between a node's exit and the check whether the launch is shutting down anyway.
EXIT_GRACE_S = 0.5


class NodeExitedError(RuntimeError):
    """A node of the graph ended while the launch was not shutting down."""


def _true(text):
    return text.lower() in ('true', '1', 'yes')


def _describe_exit(returncode):
    if returncode is None:
        return 'ended'
    if returncode < 0:
        return f'was killed by signal {-returncode}'
    return f'exited with status {returncode}'


def _end_launch_when_it_exits(name):
    """An OnProcessExit callback: a node gone while the launch is not shutting down ends it.

    Raising is how a launch file makes `ros2 launch` exit non-zero (launch logs the message,
    shuts every other process down and returns 1); a Shutdown event alone would exit 0. The
    check waits EXIT_GRACE_S: a Ctrl-C reaches the nodes and the launch at once, and a node
    may end before the launch has taken its own SIGINT.
    """
    def end_unless_shutting_down(context, returncode):
        if not context.is_shutdown:
            raise NodeExitedError(f'{name} {_describe_exit(returncode)}: stopping the graph, '
                                  'as offemma-graph does')

    def on_exit(event, context):
        if context.is_shutdown:
            return None
        return [TimerAction(period=EXIT_GRACE_S, actions=[OpaqueFunction(
            function=end_unless_shutting_down, args=[event.returncode])])]
    return on_exit


def _nodes(context, *_args, **_kwargs):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    params_file = config_path(arg['params_file'])
    sim_time = _true(arg['use_sim_time'])
    start_segment = _true(arg['start_segment'])
    sets = ([('planner_node', 'visual_prompt', arg['visual_prompt'])]
            if arg['visual_prompt'] else [])
    autostart = str(_true(arg['autostart'])).lower()
    sets.extend((name, 'autostart', autostart) for name in ('segment_node', 'planner_node')
                if start_segment or name == 'planner_node')
    if arg['camera_info_topic']:
        sets.append(('planner_node', 'camera_info_topic', arg['camera_info_topic']))
    remappings = [(topics.CAMERA_IMAGE, arg['camera_topic']),
                  (topics.ODOMETRY, arg['odometry_topic'])]
    # The discovery range as the environment has it; a Fast DDS profile unless one is set.
    env = vehicle_transport_environment(os.environ, check_dds_profile(arg['dds_profile']))
    actions = []
    for package, name in (('offemma_segment', 'segment_node'),
                          ('offemma_planner', 'planner_node')):
        if name == 'segment_node' and not start_segment:
            continue
        params = build_node_params(name, params_file, arg['namespace'], sets=sets,
                                   use_sim_time=sim_time, backend=arg['backend'] or None)
        if name == 'planner_node' and not start_segment:
            prompt = params.get('visual_prompt', DEFAULT_VISUAL_PROMPT)
            if prompt in SEGMENTED_PROMPTS:
                get_logger('offemma.launch').warning(
                    f'start_segment:=false but planner_node reads the segmentation {prompt} '
                    f'(visual_prompt {prompt}): it plans nothing until a segment_node runs '
                    'elsewhere; for the camera image alone use visual_prompt:=raw')
        node = Node(package=package, executable=name, name=name,
                    namespace=arg['namespace'], parameters=[params],
                    remappings=remappings, additional_env=env, output='screen',
                    arguments=['--ros-args', '--log-level', arg['log_level']])
        actions += [node, RegisterEventHandler(OnProcessExit(
            target_action=node, on_exit=_end_launch_when_it_exits(name)))]
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
