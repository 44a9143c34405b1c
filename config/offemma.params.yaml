# Parameters of the OFF-EMMA graph, in the ROS 2 params-file format: load with
# `--ros-args --params-file config/offemma.params.yaml` (Jazzy), `offemma-graph --params`,
# or `offemma-replay --config`. Every parameter is declared, with its description and range,
# by its node; `ros2 param describe` shows them.

/**/segment_node:
  ros__parameters:
    image_topic: /pylon_camera_node/image_raw
    image_transport: raw            # raw (sensor_msgs/Image) | compressed (CompressedImage)
    input_qos: sensor_data          # sensor_data (BEST_EFFORT: any camera driver) | reliable
    input_timeout_s: 1.0            # a camera silent this long is ERROR (0 = off)
    legend_file: legend.yaml
    stage1.backend: builtin         # builtin | segformer | torchscript
    stage1.weights: ''              # checkpoint directory (segformer) or .pt file (torchscript)
    stage1.class_map: rellis_to_groups.yaml   # network class id -> group; 'groups' = 4-group model
    stage1.device: cpu              # cpu | cuda | cuda:N
    stage1.input_width: 1024        # torchscript input size (segformer: its image processor's)
    stage1.input_height: 640
    work_width: 320                 # stage-2 (and builtin stage-1) working width, pixels
    stage2.enabled: true
    stage2.clusters: 4
    stage2.sample_pixels: 4000      # pixels the k-means is fitted on (then all are assigned)
    stage2.seed: 0
    overlay.alpha: 0.5              # weight of the mask in the overlay
    overlay.names: true             # draw label names on large regions (Set-of-Mark style)
    overlay.min_region: 0.02        # smallest named region, fraction of the image
    diagnostics.period_s: 1.0
    warn_throttle_s: 5.0            # at most one bad-frame warning per this many seconds
    oracle_labels_topic: ''         # ground-truth labels replacing stage 1 where given ('' = off)
    oracle_wait_s: 1.0              # how long a frame waits for its oracle labels
    queue_size: 1                   # frames kept for the worker (1: the newest only)
    opencv_threads: 1               # OpenCV's threads in this process (0: one per core)
    autostart: true                 # configure + activate at start; false: for a lifecycle manager

/**/planner_node:
  ros__parameters:
    # inputs
    visual_prompt: overlay          # overlay | mask | raw | none (the ablations)
    odometry_topic: /odometry/filtered
    image_topic: /pylon_camera_node/image_raw   # the camera, read with visual_prompt raw or none
    base_frame: base_link           # the vehicle frame (the Path's with path_frame: base)
    # ego history (paper: speed m/s and curvature 1/m)
    history.step_s: 1.0
    history.steps: 5
    history.min_speed_mps: 0.3      # below it curvature is taken as 0
    history.wait_s: 0.5             # how long a frame waits for odometry to cover its stamp
    history.wait_past_stamp: false  # wait for odometry past the stamp, not within 0.1 s of it
    history.buffer_s: 30.0
    # method
    method: cot-sc                  # zero-shot | cot | cot-sc | openemma | lightemma
    samples: 5                      # N chains for cot-sc (cot and zero-shot use 1)
    fusion.rule: sigma              # sigma (paper eq. 6-10) | robust (median/MAD, rejects)
    fusion.eps: 0.01
    fusion.mad_k: 3.0
    horizon.steps: 5
    horizon.dt_s: 1.0
    prompts_file: prompts/offroad.yaml
    legend_file: legend.yaml
    # limits that a parsed action must respect
    limits.max_speed_mps: 15.0
    limits.min_speed_mps: -3.0
    limits.max_abs_curvature: 1.0
    # backend
    backend: kinematic              # transformers | openai | kinematic | recorded
    model: Qwen/Qwen2.5-VL-7B-Instruct
    generation.max_new_tokens: 512
    generation.temperature: 0.7
    generation.top_p: 0.9
    generation.seed: 0
    transformers.dtype: auto        # auto | bfloat16 | float16 | float32
    transformers.device_map: auto   # auto | cpu | cuda | cuda:0 ...
    transformers.attn_implementation: sdpa
    transformers.max_image_pixels: 1003520   # images are resized to at most this many pixels
    transformers.batch_frames: 1    # frames in one generate call (set to max_in_flight to batch)
    transformers.batch_window_ms: 50.0   # a call waits this long for frames to join it
    openai.base_url: http://127.0.0.1:8000/v1   # or a list of servers of the model: [url, url]
    openai.api_key_env: OPENAI_API_KEY   # the name of the variable, never the key
    openai.timeout_s: 60.0
    openai.retries: 2
    openai.use_n: true              # ask for n choices in one request; else concurrent requests
    openai.extra_body: ''           # JSON merged into each request, e.g. '{"top_k": 0}' for vLLM
    record.path: ''                 # JSONL of every reply (any backend); '' = off
    recorded.path: ''               # JSONL to replay replies from (backend: recorded)
    # plan guard (docs/guard.md): each chain and the fused path checked against the labels
    guard.mode: report              # off | report | chains | stop | steer
    guard.file: guard.yaml          # unsafe labels, footprint, range, camera mount
    guard.labels_wait_s: 0.5        # how long a planned frame waits for its labels
    # the node's own
    diagnostics.period_s: 1.0       # seconds between /diagnostics messages
    diagnostics.warn_age_s: 1.0     # an input older than this is WARN
    input_timeout_s: 1.0            # image/odometry silent this long: one stop path, ERROR (0 = off)
    input_qos: sensor_data          # sensor_data (BEST_EFFORT: any camera driver) | reliable
    path_frame: odometry            # odometry (the odometry's frame, for nav2) | base (base_frame)
    camera_info_topic: ''           # '' = <camera namespace>/camera_info
    autostart: true                 # configure + activate at start; false: for a lifecycle manager
    max_in_flight: 1                # frames planned at once (1: the newest frame; >1: evaluation)
    time_jump.tolerance_s: 1.0      # a stamp this far behind the newest means time restarted
    guard_map_period_s: 1.0         # stamp s between two offemma/guard/traversability grids (0 = off)
