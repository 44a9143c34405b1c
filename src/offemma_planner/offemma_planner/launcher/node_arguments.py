"""What each node of offemma-graph starts with: its parameters (params file, `--set`,
`--backend`, checked and typed) and its argv (`--ros-args`, namespace, remappings), ROS-free.

Checked here, before any process starts, so that a typo or a value a node would refuse is
one usage error (exit 2) instead of a node dying at start-up. The launch file resolves the
parameters the same way (build_node_params).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from offemma_msgs_py.config import load_node_params
from offemma_planner.backends.server_pool import check_base_urls
from offemma_planner.core.errors import UsageError
from offemma_planner.guard.config import load_guard_config
from offemma_planner.node.params import NODE_ONLY_PARAMETERS, planner_node_parameters
from offemma_planner.planning.planner_config import (
    ROS_OWN_PARAMETERS,
    PlannerConfig,
    check_parameter,
    declared_value,
)
from offemma_segment import segment_params


@dataclass(frozen=True)
class NodeSpec:
    name: str          # ROS node name, also the key of its section in the params file
    module: str        # python -m module
    script: str        # console script name


NODES = (
    NodeSpec('segment_node', 'offemma_segment.segment_node', 'segment_node'),
    NodeSpec('planner_node', 'offemma_planner.node.planner_node', 'planner_node'),
)
NODE_NAMES = tuple(spec.name for spec in NODES)
#: The declared type of each planner_node parameter.
PLANNER_PARAMETER_TYPES = {spec.name: type(spec.default) for spec in planner_node_parameters()}


def parse_set(text: str) -> tuple[str, str, str]:
    """NODE:NAME=VALUE -> (node, name, value); raises UsageError saying what is wrong."""
    node, sep, rest = text.partition(':')
    if not sep or not node:
        raise UsageError(f'--set {text!r}: expected NODE:NAME=VALUE (NODE one of '
                         f'{", ".join(NODE_NAMES)})')
    if node not in NODE_NAMES:
        raise UsageError(f'--set {text!r}: unknown node {node!r} (one of {", ".join(NODE_NAMES)})')
    name, eq, value = rest.partition('=')
    name = name.strip()
    if not eq or not name:
        raise UsageError(f'--set {text!r}: expected NODE:NAME=VALUE')
    if any(c.isspace() for c in name) or name.startswith('.') or name.endswith('.'):
        raise UsageError(f'--set {text!r}: {name!r} is not a parameter name')
    try:
        yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise UsageError(f'--set {text!r}: value is not a YAML scalar: {exc}') from exc
    return node, name, value


_NAME_TOKEN = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*$')


def check_namespace(namespace: str) -> str:
    """A ROS namespace ('car1', '/fleet/car1'); raises UsageError for one rcl would refuse."""
    tokens = namespace.strip('/').split('/') if namespace.strip('/') else []
    bad = [t for t in tokens if not _NAME_TOKEN.match(t)]
    if bad:
        raise UsageError(f'--namespace {namespace!r}: {bad[0]!r} is not a valid name (letters, '
                         'digits and _, not starting with a digit)')
    return namespace


def parse_remap(text: str) -> str:
    """FROM:=TO, checked; the remapping rule is passed to every node unchanged."""
    source, sep, target = text.partition(':=')
    if not sep or not source.strip() or not target.strip():
        raise UsageError(f'--remap {text!r}: expected FROM:=TO')
    return text


def _is_planner_parameter(name: str) -> bool:
    """Whether planner_node takes a parameter of this name (its own, rclpy's or a QoS one)."""
    return (name in PLANNER_PARAMETER_TYPES or name in ROS_OWN_PARAMETERS
            or name.startswith('qos_overrides.'))


def _coerce(node: str, name: str, value: Any) -> Any:
    """Give a value the type its parameter is declared with (1 -> 1.0 for a float).

    ROS 2 refuses an integer for a double parameter at start-up; this turns the common slip
    into the intended value and any real mismatch into a clear UsageError.
    """
    if node == 'planner_node':
        wanted = PLANNER_PARAMETER_TYPES.get(name)
    else:
        declared = segment_params.PARAMETERS.get(name)
        wanted = type(declared.default) if declared is not None else None
    if wanted is None:
        return value
    value = declared_value(wanted(), value)
    if wanted is float and isinstance(value, str):
        # YAML 1.1 reads 1e-3 (no dot) as a string
        with contextlib.suppress(ValueError):
            return float(value)
    if wanted is str and not isinstance(value, str):
        return str(value) if value is not None else ''
    if not isinstance(value, wanted) or (wanted is int and isinstance(value, bool)):
        kind = segment_params.KIND_NAMES.get(wanted, f'a {wanted.__name__}')
        raise UsageError(f'{node}: parameter {name!r} takes {kind}, got {value!r}')
    return value


def build_node_params(node: str, params_file: Path, namespace: str, *,
                      sets: Sequence[tuple[str, str, str]] = (), use_sim_time: bool = False,
                      backend: str | None = None) -> dict[str, Any]:
    """The parameters one node starts with: its params-file section, then --set/--backend.

    Resolved here, with the namespace, because a params-file section named `planner_node`
    does not apply to `/ns/planner_node` in ROS 2; the launch file does the same.
    """
    params = dict(load_node_params(node, params_file, namespace))
    unknown = sorted(name for name in params if not _is_parameter_of(node, name))
    if unknown:
        raise UsageError(f'{params_file}: {node} has no parameter(s) {", ".join(unknown)}')
    overrides: list[tuple[str, str, str]] = []
    if backend:
        overrides.append(('planner_node', 'backend', backend))
    overrides.extend(sets)
    for target, name, text in overrides:
        if target != node:
            continue
        if not _is_parameter_of(node, name):
            raise UsageError(f'--set {target}:{name}=...: {node} has no parameter {name!r}')
        params[name] = yaml.safe_load(text) if text.strip() else ''
    if use_sim_time:
        params['use_sim_time'] = True
    resolved = {name: _coerce(node, name, value) for name, value in params.items()}
    _check_values(node, resolved)
    return resolved


def _is_parameter_of(node: str, name: str) -> bool:
    if node == 'planner_node':
        return _is_planner_parameter(name)
    return not segment_params.unknown_parameters({name: None})


def _check_values(node: str, params: Mapping[str, Any]) -> None:
    """Each value against its declared range and choices (and the planner's across-field
    rules), so that a value the node would refuse fails here, before anything starts."""
    if node == 'planner_node':
        try:
            config = PlannerConfig.from_params(params)
            for spec in NODE_ONLY_PARAMETERS:
                if spec.name in params:
                    check_parameter(spec, declared_value(spec.default, params[spec.name]))
            _check_planner_files(config)
        except (ValueError, FileNotFoundError) as exc:
            raise UsageError(f'planner_node: {exc}') from None
        return
    for name, value in params.items():
        problem = segment_params.value_problem(name, value) \
            if name in segment_params.PARAMETERS else None
        if problem:
            raise UsageError(f'segment_node: parameter {problem}')


def _check_planner_files(config: PlannerConfig) -> None:
    """What the planner reads or parses at start-up beyond its parameters' ranges: the
    guard's file (whatever guard.mode, as the node loads it) and, for the openai backend,
    the server URLs; so that a value the node would die on is refused here."""
    try:
        load_guard_config(config.guard_file)
    except FileNotFoundError as exc:
        raise ValueError(f'guard.file: {exc}') from None
    if config.backend == 'openai':
        check_base_urls(config.openai_base_url)


def node_command(spec: NodeSpec, params_path: Path, namespace: str, remaps: Sequence[str],
                 log_level: str | None) -> list[str]:
    """The argv of one node: its console script next to the interpreter, else -m."""
    script = Path(sys.executable).with_name(spec.script)
    head = [str(script)] if script.is_file() and os.access(script, os.X_OK) else [
        sys.executable, '-m', spec.module]
    argv = [*head, '--ros-args', '--params-file', str(params_path)]
    if namespace.strip('/'):
        argv += ['-r', f'__ns:=/{namespace.strip("/")}']
    for rule in remaps:
        argv += ['-r', rule]
    if log_level:
        argv += ['--log-level', log_level]
    return argv
