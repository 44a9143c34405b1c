#!/bin/bash
# Source ROS and the workspace, put the venv's Python packages (torch, transformers, ...)
# on the path of the apt Python that runs the nodes, then run the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
for site in /opt/offemma-venv/lib/python3*/site-packages; do
    export PYTHONPATH="${site}${PYTHONPATH:+:${PYTHONPATH}}"
done
exec "$@"
