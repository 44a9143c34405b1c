"""The OFF-EMMA graph on a Jazzy install: segment_node and planner_node.

    ros2 launch offemma_planner offemma.launch.py [namespace:=NS] [params_file:=FILE]
        [use_sim_time:=true] [start_segment:=false] [backend:=NAME]
        [camera_topic:=TOPIC] [odometry_topic:=TOPIC] [log_level:=info]

The parameters are resolved per node the way offemma-graph does it (params-file section,
including a namespaced `/NS/node` one, then backend/use_sim_time), because a plain
`planner_node:` section does not apply to `/NS/planner_node` in ROS 2.
"""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from offemma_msgs_py import topics
from offemma_msgs_py.config import config_path
from offemma_planner.graph import build_node_params, transport_environment

ARGUMENTS = {
    'namespace': ('', 'namespace of both nodes'),
    'params_file': ('offemma.params.yaml', 'ROS 2 params file (path or name in config/)'),
    'use_sim_time': ('false', 'follow /clock'),
    'start_segment': ('true', 'start segment_node (false for visual_prompt raw or none)'),
    'backend': ('', 'planner backend override (kinematic, transformers, openai, recorded)'),
    'camera_topic': (topics.CAMERA_IMAGE, 'camera image topic'),
    'odometry_topic': (topics.ODOMETRY, 'odometry topic'),
    'log_level': ('info', 'log level of both nodes'),
}


def _true(text):
    return text.lower() in ('true', '1', 'yes')


def _nodes(context, *_args, **_kwargs):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGUMENTS}
    params_file = config_path(arg['params_file'])
    sim_time = _true(arg['use_sim_time'])
    remappings = [(topics.CAMERA_IMAGE, arg['camera_topic']),
                  (topics.ODOMETRY, arg['odometry_topic'])]
    # The Fast DDS shared-memory profile for raw frames, unless the user set one.
    env = transport_environment(os.environ)
    nodes = []
    for package, name in (('offemma_segment', 'segment_node'),
                          ('offemma_planner', 'planner_node')):
        if name == 'segment_node' and not _true(arg['start_segment']):
            continue
        params = build_node_params(name, params_file, arg['namespace'], use_sim_time=sim_time,
                                   backend=arg['backend'] or None)
        nodes.append(Node(package=package, executable=name, name=name,
                          namespace=arg['namespace'], parameters=[params],
                          remappings=remappings, additional_env=env, output='screen',
                          arguments=['--ros-args', '--log-level', arg['log_level']]))
    return nodes


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, (default, text) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
