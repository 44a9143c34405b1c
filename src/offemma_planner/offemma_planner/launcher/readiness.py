"""When offemma-graph's nodes count as started: each is in the ROS graph and subscribes to
an image. Both nodes load their models first and subscribe last, so frames sent from then
on are processed. The one part of the launcher that runs rclpy (a probe node of its own).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

#: The subscription types that make a node count as started.
READY_TOPIC_TYPES = frozenset({'sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'})
#: Seconds between the "still waiting" lines.
NOTE_EVERY_S = 30.0


def subscribes_to_an_image(probe: Node, name: str, namespace: str) -> bool:
    """Whether node `name` in `namespace` (absolute) is discovered and subscribes to an image."""
    try:
        subscriptions = probe.get_subscriber_names_and_types_by_node(name, namespace)
    except Exception:  # noqa: BLE001 - not discovered yet (NodeNameNonExistentError)
        return False
    return any(READY_TOPIC_TYPES.intersection(types) for _, types in subscriptions)


def wait_until_ready(names: Sequence[str], namespace: str, *, running: Callable[[], bool],
                     pause: Callable[[float], None], say: Callable[[str], None]) -> bool:
    """Block until every node is in the ROS graph and subscribes to an image; False when
    running() turned false first (a child died or a stop was requested). pause(s) sleeps
    between looks; say(line) logs."""
    ns = '/' + namespace.strip('/')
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
            missing = [name for name in names if not subscribes_to_an_image(probe, name, ns)]
            if not missing:
                return True
            if time.monotonic() > next_note:
                say(f'offemma-graph: still waiting for {", ".join(missing)} (loading a model?)')
                next_note = time.monotonic() + NOTE_EVERY_S
            pause(0.1)
        return False
    finally:
        if probe is not None:
            with contextlib.suppress(Exception):
                probe.destroy_node()
        rclpy.shutdown(context=context)
