"""Shared vocabulary of the OFF-EMMA graph: topic names, QoS profiles, message<->numpy
conversions, the reasoning record schema and the colour legend.

Nothing here imports rclpy at import time except `qos`, `diagnostics` and `parameters`, so
the replay tool and the plain algorithm modules can use it on rosbags messages alone.
"""

from .ego import EgoState
from .image import (
    ImageConversionError,
    compressed_to_rgb,
    image_to_numpy,
    image_to_rgb,
    numpy_to_image,
    rgb_to_compressed,
)
from .legend import Label, Legend, load_legend
from .odometry import odometry_to_ego_state, quaternion_to_yaw, yaw_to_quaternion
from .path import make_header, path_to_trajectory, trajectory_to_path
from .reasoning import REASONING_SCHEMA, decode_reasoning, encode_reasoning
from .stamps import sec_to_sec_nanosec, stamp_to_ns, stamp_to_sec
from .types import MsgTypes, rclpy_types, typestore_types

__all__ = [
    'REASONING_SCHEMA',
    'EgoState',
    'ImageConversionError',
    'Label',
    'Legend',
    'MsgTypes',
    'compressed_to_rgb',
    'decode_reasoning',
    'encode_reasoning',
    'image_to_numpy',
    'image_to_rgb',
    'load_legend',
    'make_header',
    'numpy_to_image',
    'odometry_to_ego_state',
    'path_to_trajectory',
    'quaternion_to_yaw',
    'rclpy_types',
    'rgb_to_compressed',
    'sec_to_sec_nanosec',
    'stamp_to_ns',
    'stamp_to_sec',
    'trajectory_to_path',
    'typestore_types',
    'yaw_to_quaternion',
]
