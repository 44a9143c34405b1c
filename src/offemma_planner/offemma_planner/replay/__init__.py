"""Replay RELLIS-3D (or generated) bags through the OFF-EMMA graph and score its paths.

`cli` is `offemma-replay` (parser -> `settings` -> `session`, `matrix` or `suite`); `session`
runs one replay in named steps (prepare, run, write the report); the plain modules
(`settings`, `shards`, `merge`, `prefetch`) import no ROS; `runner` and `recorder` are the
thin ROS adapters. Bags, scoring, reports and plots come from `evaluation`.
"""
