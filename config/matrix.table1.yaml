# The paper's Table 1 for one backbone: zero-shot, OpenEMMA, LightEMMA and OFF-EMMA on the
# same bags, printed in Table 1's layout. The backend is an OpenAI-compatible server (vLLM);
# the model comes from --model (Qwen/Qwen2.5-VL-7B-Instruct by default, or
# meta-llama/Llama-3.2-11B-Vision-Instruct) and the server from
# --set planner_node:openai.base_url=... (default http://127.0.0.1:8000/v1):
#   offemma-replay BAG --matrix config/matrix.table1.yaml --model MODEL --out DIR
# The baselines see the camera image without the visual prompt and sample one chain; the
# chained ones ask in several calls (openemma 4, lightemma 3; config/prompts/offroad.yaml,
# docs/planner.md). OFF-EMMA is COT-SC over N = 5 chains with the VP-Block's overlay.
common:
  backend: openai
rows:
  - {name: zero-shot, method: zero-shot, vp: off, samples: 1}
  - {name: openemma, method: openemma, vp: off, samples: 1}
  - {name: lightemma, method: lightemma, vp: off, samples: 1}
  - {name: off-emma, method: cot-sc, vp: on, samples: 5}
