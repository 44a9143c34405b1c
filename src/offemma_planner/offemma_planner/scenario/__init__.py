"""Obstacle scenarios (the paper's Table 2): obstacles put into bags, and success scoring.

Plain modules, no ROS: `model` (obstacles, cases, the manifest, the settings), `geometry`
(the swept footprint and the obstacle's clearance), `placement` (where an obstacle goes on the
bag's own recorded path), `sprites` (what it looks like and how it is drawn into a camera
frame), `success` (per-frame and per-case success, the Table 2 rows), `builder` (the case
bags), `suite` (a replayed suite's report and plots) and `cli` (`offemma-scenario`).
"""
