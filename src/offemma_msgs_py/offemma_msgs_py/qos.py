"""QoS profiles of the graph's topics, in one place (imports rclpy).

Raw 1920x1200 camera frames are 6.9 MB; see the README's Transport section for why images
are RELIABLE with a shallow history (BEST_EFFORT lost almost every large frame between two
processes here with Fast DDS's builtin transports), and bench/bench_transport.py for the
measurement. offemma-graph adds config/fastdds_shm.xml (shared memory that holds whole
frames) for its nodes; these profiles stay what a stock `ros2 topic echo` matches.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

# Camera and segmentation images: reliable so that large frames arrive whole; depth 1 so a
# slow consumer gets the newest frame rather than a backlog. A stock `ros2 topic echo`
# (reliable, volatile) matches these publishers.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# Odometry is small and the history needs every sample. A replay sends the planner's
# history.buffer_s of it (30 s at 50 Hz: 1,500 samples) in one burst before its first frame;
# 2,000 kept on each side lose none of it while the planner is busy (100 lost all but the
# last 100 of such a burst to a reader that took nothing meanwhile).
ODOMETRY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)

# Planner outputs: every plan matters to a recorder or the replay scorer.
PLAN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

# Maps (the plan guard's traversability grid): as nav2's map_server publishes /map, the
# newest one kept for a subscriber that joins later (transient local, reliable, depth 1).
# A reader asking for volatile durability matches it too (rviz2's default, ros2 topic echo).
MAP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def image_qos_keeping(frames: int) -> QoSProfile:
    """IMAGE_QOS, keeping `frames` samples where that is more than its depth: K frames sent
    at once (a replay's frames in flight) must all be kept until they are taken."""
    if frames <= IMAGE_QOS.depth:
        return IMAGE_QOS
    return QoSProfile(history=IMAGE_QOS.history, depth=frames,
                      reliability=IMAGE_QOS.reliability, durability=IMAGE_QOS.durability)


CAMERA_INFO_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)

#: The nodes' `input_qos` choices for the vehicle's own inputs (camera, camera_info,
#: odometry): sensor_data (BEST_EFFORT) matches BEST_EFFORT and RELIABLE publishers alike,
#: as most camera drivers publish; reliable asks every publisher for RELIABLE delivery
#: (what offemma-replay sets for its graph: a best-effort reader may lose part of a burst).
INPUT_QOS_CHOICES = ('sensor_data', 'reliable')


def input_qos(profile: QoSProfile, choice: str) -> QoSProfile:
    """`profile` (IMAGE_QOS, ODOMETRY_QOS, CAMERA_INFO_QOS or image_qos_keeping's) for a
    vehicle input read as `choice` (INPUT_QOS_CHOICES): its depth kept, BEST_EFFORT for
    sensor_data. ValueError for another choice."""
    if choice not in INPUT_QOS_CHOICES:
        raise ValueError(f'input_qos {choice!r} is not one of {", ".join(INPUT_QOS_CHOICES)}')
    reliability = (ReliabilityPolicy.RELIABLE if choice == 'reliable'
                   else ReliabilityPolicy.BEST_EFFORT)
    return QoSProfile(history=profile.history, depth=profile.depth, reliability=reliability,
                      durability=DurabilityPolicy.VOLATILE)
