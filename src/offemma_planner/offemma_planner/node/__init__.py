"""planner_node and its bookkeeping. `planner_node` is the ROS wiring (parameters, topics,
threads); the rest are plain classes it feeds: the parameter table and its declaration
(`params`, `declared_parameters`), the parts the callbacks and workers share under one lock
(`shared_state`), the pending frames (`frame_slot`), the inputs and their timeline
(`inputs`, `timeline`, `labels_buffer`), the guard's inputs (`frame_guard`), planner changes
(`planner_switch`, `planner_leases`), what becomes of a plan (`plan_outcome`,
`planned_record`, `chain_markers`) and the counters and statuses (`stats`, `diagnostics`).
Only `planner_node` and `chain_markers` use ROS beyond message and parameter types."""
