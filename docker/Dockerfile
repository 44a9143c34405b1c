# OFF-EMMA for ROS 2 Jazzy: both nodes, built with colcon, started by the launch file.
#
#   docker build -f docker/Dockerfile -t offemma .          (from the repository root)
#   docker run --rm -it --gpus all --ipc=host --network=host offemma
#
# GPU: install the NVIDIA Container Toolkit on the host; `--gpus all` then exposes the GPUs
# and PyPI's torch wheels bring their CUDA libraries. Without --gpus the graph runs on CPU.
# --ipc=host (or --shm-size=2g) gives Fast DDS shared memory room for raw camera frames.
# The shared-memory profile goes with LOCALHOST discovery (docs/graph.md, Transport); for
# viewers on other hosts run with -e FASTRTPS_DEFAULT_PROFILES_FILE=.../fastdds_udp.xml
# -e ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET.
FROM ros:jazzy

ENV DEBIAN_FRONTEND=noninteractive \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip python3-venv python3-colcon-common-extensions python3-yaml \
        ros-jazzy-launch-ros ros-jazzy-common-interfaces \
    && rm -rf /var/lib/apt/lists/*

# Python deps in a venv that also sees the ROS packages (rclpy and messages come from apt).
COPY constraints.txt /tmp/offemma/constraints.txt
RUN python3 -m venv --system-site-packages /opt/offemma-venv \
    && /opt/offemma-venv/bin/pip install -c /tmp/offemma/constraints.txt \
        torch torchvision transformers accelerate safetensors tokenizers \
        opencv-python-headless isal rosbags mcap pillow

COPY . /ws/src/offemma
WORKDIR /ws
RUN . /opt/ros/jazzy/setup.sh \
    && colcon build --base-paths src/offemma/src --install-base /ws/install \
        --build-base /ws/build --event-handlers console_direct-

ENV OFFEMMA_CONFIG_DIR=/ws/src/offemma/config \
    FASTRTPS_DEFAULT_PROFILES_FILE=/ws/src/offemma/config/fastdds_shm.xml \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    HF_HOME=/models/hf

ENTRYPOINT ["/ws/src/offemma/docker/entrypoint.sh"]
CMD ["ros2", "launch", "offemma_planner", "offemma.launch.py"]
