"""Replay RELLIS-3D (or generated) bags through the OFF-EMMA graph and score its paths.

The plain modules (bags, drives, scene, scoring, report, plots, settings) import no ROS, so
they can be tested and reused on their own; runner and recorder are the thin ROS adapters;
session runs one replay in named steps (prepare, run, write the report), matrix a row of
them each; cli is `offemma-replay` (parser -> settings -> session or matrix); make_bag is
`offemma-make-bag`.
"""
