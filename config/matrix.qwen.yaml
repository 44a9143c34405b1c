# The paper's Table 3 ablation with Qwen2.5-VL-7B-Instruct in-process (transformers; needs
# the weights locally and a GPU). For an OpenAI-compatible server use backend: openai and set
# planner_node:openai.base_url (see the README).
common:
  backend: transformers
  model: Qwen/Qwen2.5-VL-7B-Instruct
rows:
  - {name: cot, method: cot, vp: off}
  - {name: cot-vp, method: cot, vp: on}
  - {name: cot-sc, method: cot-sc, vp: off, samples: 5}
  - {name: off-emma, method: cot-sc, vp: on, samples: 5}
  - {name: zero-shot, method: zero-shot, vp: off}
