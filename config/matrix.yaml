# offemma-replay BAG --matrix config/matrix.yaml --out DIR
# One replay per row over the same bag, printed as the rows of one table (the paper's
# Tables 1 and 3). Each row may set: name, method, vp (on | off), visual_prompt, samples,
# backend, model, set (a list of NODE:NAME=VALUE), config (a params file). `common` applies
# to every row first. With the model-free kinematic backend every row gives the same paths
# (it ignores the image and samples one answer): that row measures the graph, not a model.
common:
  backend: kinematic
rows:
  - {name: zero-shot, method: zero-shot, vp: off}
  - {name: cot, method: cot, vp: off}
  - {name: cot-vp, method: cot, vp: on}
  - {name: cot-sc, method: cot-sc, vp: off}
  - {name: off-emma, method: cot-sc, vp: on}
