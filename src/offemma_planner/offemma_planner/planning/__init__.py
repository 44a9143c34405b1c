"""The planner as the paper describes it: the configuration (`planner_config`), the prompts
(`prompts`), one frame planned with N sampled chains and fused (`planner`), and the plan guard
applied to a planned frame (`guarded_plan`). ROS-free; imports `core`, `guard`, `backends`."""
