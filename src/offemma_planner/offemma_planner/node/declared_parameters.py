"""How planner_node turns its parameter table (node_params) into ROS parameters and back.

Kept out of the node so that what `ros2 param describe` shows, which start-up values are
converted before they are declared, and which names the planner reads can be tested
without starting a node. The one ROS import is the descriptor's message type, through the
vocabulary's parameter_descriptor.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor

from offemma_msgs_py.parameters import parameter_descriptor
from offemma_planner.node.params import READ_ONLY_PARAMETERS, planner_node_parameters
from offemma_planner.planning.planner_config import (
    PLANNER_PARAMETERS,
    ROS_OWN_PARAMETERS,
    ParameterSpec,
    declared_value,
)

#: The parameters PlannerConfig reads (the node's own ones are left out).
PLANNER_PARAMETER_NAMES = frozenset(spec.name for spec in PLANNER_PARAMETERS)

#: additional_constraints of a read-only parameter: why `ros2 param set` refuses it.
READ_ONLY_CONSTRAINT = 'fixed at start-up (subscriptions depend on it)'


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The parameter's descriptor: type, description, range, and read-only with the reason."""
    read_only = spec.name in READ_ONLY_PARAMETERS
    return parameter_descriptor(
        spec.name, spec.default, spec.description, spec.range, read_only=read_only,
        constraints=READ_ONLY_CONSTRAINT if read_only else '')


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
