"""The paper's equations, plain Python and numpy, no ROS: the ego history (`history`), the
model's answer parsed (`parsing`), speed and curvature integrated into a path (`kinematics`),
COT-SC fusion of the sampled chains (`cot_sc`), the pinhole camera on flat ground (`camera`)
and the one usage error of the command lines (`errors`). Imports nothing else of ours."""
