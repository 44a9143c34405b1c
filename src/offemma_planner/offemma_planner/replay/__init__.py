"""Replay RELLIS-3D (or generated) bags through the OFF-EMMA graph and score its paths.

`cli` is `offemma-replay` (parser -> `settings` -> `session`, `matrix` or `suite`); `session`
runs one replay in named steps (prepare, run, write the report), with `out_dir` (the output
directory's checks), `job` (what the steps hand on) and `frame_scorer` (each answer scored as
it comes). The run itself: `graph_process` (the graph as a child process, graphs already
running), `replay_node` (the rclpy node), `wire` (bag messages in the form sent), `feeder`
(odometry, /clock and frames in stamp order), `pacing` (the loop, lockstep or rate) and
`outcome` (an answer as an outcome to score). The plain modules (`settings`, `shards`,
`merge`, `prefetch`, `outcome`, `out_dir`, `job`) import no ROS module themselves;
`replay_node`, `wire` and `recorder` are the thin ROS adapters. Bags, scoring, reports and
plots come from `evaluation`.
"""
