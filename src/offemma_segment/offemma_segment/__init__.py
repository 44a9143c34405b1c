"""OFF-EMMA VP-Block: OFFSEG-style two-stage segmentation of the front camera image
into a colour-labelled visual prompt.

Modules: `pipeline` (VisualPromptPipeline, the one entry point, no ROS), `stage1` (builtin
heuristic, SegFormer, TorchScript), `stage2` (Lab k-means, clusters named by colour),
`class_map` (class ids -> the four groups), `evaluate` (IoU against RELLIS-3D labels), `cli`,
`train` (offemma-train-segformer) and `segment_node` (the ROS 2 adapter).
"""
