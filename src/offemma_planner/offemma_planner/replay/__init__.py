"""Replay RELLIS-3D (or generated) bags through the OFF-EMMA graph and score its paths.

The plain modules (bags, drives, scene, scoring, report, plots, matrix) import no ROS, so they
can be tested and reused on their own; runner and recorder are the thin ROS adapters, cli ties
them together as `offemma-replay`, make_bag is `offemma-make-bag`.
"""
