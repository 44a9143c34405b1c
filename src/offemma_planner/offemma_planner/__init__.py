"""OFF-EMMA planner: a vision-language model plans the next seconds from the visual prompt
and the ego history, fused by COT-SC; plus the graph launcher and the RELLIS-3D replay."""
