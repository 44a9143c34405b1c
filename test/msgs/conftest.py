"""Fixtures of the vocabulary tests: every conversion runs on rclpy and rosbags messages."""

from __future__ import annotations

import pytest
from rosbags.typesys import Stores, get_typestore

from offemma_msgs_py import rclpy_types, typestore_types

TYPES = {'rclpy': rclpy_types(), 'rosbags': typestore_types(get_typestore(Stores.ROS2_JAZZY))}


@pytest.fixture(params=sorted(TYPES))
def types(request):
    """The message classes of one library (the test runs once per library)."""
    return TYPES[request.param]
