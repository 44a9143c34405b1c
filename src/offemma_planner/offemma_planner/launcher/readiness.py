"""When offemma-graph's nodes count as started: each is in the ROS graph and subscribes to
an image. Both nodes load their models first and subscribe last, so frames sent from then
on are processed. The one part of the launcher that runs rclpy (a probe node of its own).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Collection, Mapping, Sequence

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from offemma_planner.launcher.transport import transport_environment

#: The subscription types that make a node count as started.
READY_TOPIC_TYPES = frozenset({'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'})
#: What of the nodes' environment decides whom the probe discovers, and how.
TRANSPORT_VARIABLES = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS',
                       'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')
#: Seconds between the "still waiting" lines.
NOTE_EVERY_S = 30.0
#: Seconds between looks at the ROS graph (the ready line is the replay's start-up path).
POLL_S = 0.02


def subscribes_to_an_image(probe: Node, name: str, namespace: str) -> bool:
    """Whether node `name` in `namespace` (absolute) is discovered and subscribes to an image."""
    try:
        subscriptions = probe.get_subscriber_names_and_types_by_node(name, namespace)
    except Exception:  # noqa: BLE001 - not discovered yet (NodeNameNonExistentError)
        return False
    return any(READY_TOPIC_TYPES.intersection(types) for _, types in subscriptions)


def is_in_graph(probe: Node, name: str, namespace: str) -> bool:
    """Whether node `name` in `namespace` (absolute) is discovered at all: an unconfigured
    lifecycle node subscribes to nothing yet."""
    return (name, namespace) in probe.get_node_names_and_namespaces()


def wait_until_ready(names: Sequence[str], namespace: str, *, running: Callable[[], bool],
                     pause: Callable[[float], None], say: Callable[[str], None],
                     environment: Mapping[str, str] | None = None,
                     unconfigured: Collection[str] = ()) -> bool:
    """Block until every node is in the ROS graph and subscribes to an image (those in
    `unconfigured`, left for a lifecycle manager: only in the graph); False when running()
    turned false first (a child died or a stop was requested). pause(s) sleeps between
    looks; say(line) logs. `environment`: the nodes' own, whose discovery range and Fast DDS
    profile the probe takes (else the replay's rule, transport_environment)."""
    ns = '/' + namespace.strip('/')
    # the probe on the nodes' Fast DDS profile: on Fast DDS's defaults it found nodes on the
    # shared-memory profile only at a periodic announcement, seconds after they subscribed
    if environment is None:
        os.environ.update(transport_environment(os.environ))
    else:
        os.environ.update({key: environment[key] for key in TRANSPORT_VARIABLES
                           if key in environment})
    context = rclpy.Context()
    # args: not the launcher's argv, whose --remap FROM:=TO rcl would take as its own.
    rclpy.init(args=['offemma-graph'], context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    probe = None
    try:
        probe = rclpy.create_node('offemma_graph_probe', context=context,
                                  start_parameter_services=False, enable_rosout=False)
        next_note = time.monotonic() + NOTE_EVERY_S
        while running():
            missing = [name for name in names if not (
                is_in_graph(probe, name, ns) if name in unconfigured
                else subscribes_to_an_image(probe, name, ns))]
            if not missing:
                return True
            if time.monotonic() > next_note:
                say(f'offemma-graph: still waiting for {", ".join(missing)} (loading a model?)')
                next_note = time.monotonic() + NOTE_EVERY_S
            pause(POLL_S)
        return False
    finally:
        if probe is not None:
            with contextlib.suppress(Exception):
                probe.destroy_node()
        rclpy.shutdown(context=context)
