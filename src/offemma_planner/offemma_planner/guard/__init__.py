"""The plan guard, ROS-free; imports only `core`: a trajectory swept with the vehicle's
footprint and judged against the VP-Block's labels through the camera model (`plan_guard`),
its settings (`config`), the bird's-eye memory in the odometry frame (`memory`), the obstacle
tracks and their predicted motion (`tracking`), and the alternatives it may publish instead:
the steer fan and the feasible stop (`steer`)."""
