"""The plan guard: a trajectory swept with the vehicle's footprint and judged against the
VP-Block's labels through the camera model (`plan_guard`). ROS-free; imports only `core`."""
