"""The sampled chains of a plan as a visualization_msgs/MarkerArray (RViz, Foxglove).

Each chain is a LINE_STRIP from the vehicle in the Path's frame, coloured by its index; the
chains COT-SC kept are drawn thicker and more opaque, and chains the plan guard found unsafe
are red. A DELETEALL first clears the last frame's chains.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

from visualization_msgs.msg import Marker, MarkerArray

from offemma_planner.node.path_frame import ORIGIN, EgoPose, path_poses
from offemma_planner.planning.planner import PlanResult

CHAIN_COLOURS = ((0.9, 0.3, 0.1), (0.1, 0.6, 0.9), (0.2, 0.8, 0.2), (0.9, 0.8, 0.1),
                 (0.7, 0.3, 0.9), (0.1, 0.9, 0.8), (0.9, 0.4, 0.7), (0.5, 0.5, 0.5))
#: An unsafe chain (the plan guard's verdict): pure red, which no index colour is.
UNSAFE_COLOUR = (1.0, 0.0, 0.0)


def chain_markers(types: Any, result: PlanResult, header: Any,
                  unsafe: Collection[int] = (), ego: EgoPose = ORIGIN) -> MarkerArray:
    """The chains with a trajectory, under `header` (the image stamp, the Path's frame),
    moved by ego as the Path is (path_frame.path_poses); the chains whose index is in
    `unsafe` in UNSAFE_COLOUR."""
    markers = MarkerArray()
    markers.markers.append(Marker(header=header, action=Marker.DELETEALL, ns='chains'))
    for chain in result.chains:
        if chain.trajectory is None:
            continue
        marker = Marker(header=header, ns='chains', id=int(chain.index),
                        type=Marker.LINE_STRIP, action=Marker.ADD)
        marker.pose.orientation.w = 1.0
        marker.scale.x = 0.08 if chain.kept else 0.04
        r, g, b = (UNSAFE_COLOUR if chain.index in unsafe
                   else CHAIN_COLOURS[chain.index % len(CHAIN_COLOURS)])
        marker.color.r, marker.color.g, marker.color.b = r, g, b
        marker.color.a = 0.9 if chain.kept else 0.4
        marker.points = [types.Point(x=float(x), y=float(y), z=0.0)
                         for x, y, _ in path_poses(chain.trajectory, ego)]
        markers.markers.append(marker)
    return markers
