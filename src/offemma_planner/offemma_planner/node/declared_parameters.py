"""How planner_node turns its parameter table (node_params) into ROS parameters and back.

Kept out of the node so that what `ros2 param describe` shows, which start-up values are
converted before they are declared, which names the planner reads and what each node-only
value is for can be tested without starting a node. The ROS imports are message and value
types only (the descriptor, through the vocabulary's parameter_descriptor, and Parameter).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, MutableMapping
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.parameter import Parameter

from offemma_msgs_py import topics
from offemma_msgs_py.parameters import parameter_descriptor
from offemma_planner.node.params import CHOICES, READ_ONLY_PARAMETERS, planner_node_parameters
from offemma_planner.planning.planner_config import (
    PLANNER_PARAMETERS,
    ROS_OWN_PARAMETERS,
    ParameterSpec,
    PlannerConfig,
    declared_value,
)

#: The parameters PlannerConfig reads (the node's own ones are left out).
PLANNER_PARAMETER_NAMES = frozenset(spec.name for spec in PLANNER_PARAMETERS)

#: additional_constraints of a read-only parameter: why `ros2 param set` refuses it.
READ_ONLY_CONSTRAINT = 'fixed at start-up (subscriptions depend on it)'


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The parameter's descriptor: type, description, range, its choices, and read-only
    with the reason."""
    read_only = spec.name in READ_ONLY_PARAMETERS
    constraints = [f'one of: {", ".join(CHOICES[spec.name])}'] if spec.name in CHOICES else []
    if read_only:
        constraints.append(READ_ONLY_CONSTRAINT)
    return parameter_descriptor(
        spec.name, spec.default, spec.description, spec.range, read_only=read_only,
        constraints='; '.join(constraints))


def converted_overrides(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The start-up values (params file, -p) that must be declared as another value, by
    name: declared_value's conversions (an int for a float, a list or a YAML boolean for a
    string), which ROS would otherwise refuse as the wrong type."""
    converted = {}
    for spec in planner_node_parameters():
        if spec.name in overrides:
            given = overrides[spec.name]
            value = declared_value(spec.default, given)
            if value is not given:
                converted[spec.name] = value
    return converted


def unknown_overrides(names: Iterable[str]) -> list[str]:
    """The start-up parameter names the node neither declares nor gets from rclpy, sorted."""
    known = {spec.name for spec in planner_node_parameters()} | ROS_OWN_PARAMETERS
    return sorted(set(names) - known)


def planner_params(value_of: Callable[[str], Any]) -> dict[str, Any]:
    """The planner's parameters (PlannerConfig.from_params' input) from the node's values."""
    return {spec.name: value_of(spec.name) for spec in PLANNER_PARAMETERS}


def planner_changes(changes: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """The (name, value) changes a set-parameters request makes to the planner's parameters;
    the node's own ones are left out."""
    return {name: value for name, value in changes if name in PLANNER_PARAMETER_NAMES}


def declare_parameters(declare: Callable[[str, Any, ParameterDescriptor], object],
                       overrides: MutableMapping[str, Parameter]) -> list[str]:
    """Declare every parameter of the table with its descriptor through `declare` (the node's
    declare_parameter), first turning the start-up values in `overrides` (rclpy's, by name)
    that ROS would refuse as the wrong type into the declared type; returns the start-up
    names nothing declares, for the node to warn about."""
    converted = converted_overrides({name: p.value for name, p in overrides.items()})
    for name, value in converted.items():
        overrides[name] = Parameter(name, value=value)
    for spec in planner_node_parameters():
        declare(spec.name, spec.default, descriptor(spec))
    return unknown_overrides(overrides)


class PlannerNodeParameters:
    """planner_node's parameter values by what they are for, each read through value_of (the
    node's get_parameter(name).value) when asked, so that a value set at run time is seen."""

    def __init__(self, value_of: Callable[[str], Any]) -> None:
        self._value_of = value_of

    def planner_params(self) -> dict[str, Any]:
        """PlannerConfig.from_params' input."""
        return planner_params(self._value_of)

    def planner_config(self) -> PlannerConfig:
        return PlannerConfig.from_params(self.planner_params())

    def image_topic(self, visual_prompt: str) -> str:
        """The image the node plans on: the camera (image_topic) for raw, and for none, which
        plans on the camera's stamps without sending the image; else the segment node's."""
        if visual_prompt in ('raw', 'none'):
            return str(self._value_of('image_topic'))
        return topics.VISUAL_PROMPT_TOPICS[visual_prompt]

    @property
    def max_in_flight(self) -> int:
        return int(self._value_of('max_in_flight'))

    @property
    def time_jump_tolerance_s(self) -> float:
        return float(self._value_of('time_jump.tolerance_s'))

    @property
    def diagnostics_period_s(self) -> float:
        return float(self._value_of('diagnostics.period_s'))

    @property
    def input_ages_s(self) -> tuple[float, float]:
        """The ages (s) at which an input's status turns WARN, and ERROR (lost; 0: never)."""
        return (float(self._value_of('diagnostics.warn_age_s')),
                float(self._value_of('input_timeout_s')))

    @property
    def input_timeout_s(self) -> float:
        return float(self._value_of('input_timeout_s'))

    @property
    def input_qos(self) -> str:
        return str(self._value_of('input_qos'))

    @property
    def path_frame(self) -> str:
        return str(self._value_of('path_frame'))

    @property
    def guard_map_period_s(self) -> float:
        """Stamp seconds between two traversability grids (0: none)."""
        return float(self._value_of('guard_map_period_s'))

    @property
    def use_sim_time(self) -> bool:
        return bool(self._value_of('use_sim_time'))


#: The topic parameters the node resolves (namespace, remapping) before declaring them.
TOPIC_PARAMETERS = ('odometry_topic', 'image_topic', 'camera_info_topic')


def resolve_topic_overrides(overrides: MutableMapping[str, Parameter],
                            resolve: Callable[[str], str]) -> dict[str, str]:
    """Put the topics the node subscribes to, resolved by `resolve` (the node's
    resolve_topic_name: namespace and `-r` remappings), into the start-up values, so that
    `ros2 param get` shows the names actually used; camera_info_topic '' follows the camera
    (topics.camera_info_topic). Returns them by parameter name."""
    defaults = {spec.name: spec.default for spec in planner_node_parameters()}
    given = {name: str(overrides[name].value if name in overrides else defaults[name])
             for name in TOPIC_PARAMETERS}
    resolved = {name: resolve(given[name]) for name in ('odometry_topic', 'image_topic')}
    resolved['camera_info_topic'] = (resolve(given['camera_info_topic'])
                                     if given['camera_info_topic']
                                     else topics.camera_info_topic(resolved['image_topic']))
    for name, value in resolved.items():
        overrides[name] = Parameter(name, value=value)
    return resolved
