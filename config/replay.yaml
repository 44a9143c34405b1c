# Defaults of offemma-replay (`--replay-config FILE` to use another file; options override).
topics:                      # bag topics (RELLIS-3D names)
  camera: /pylon_camera_node/image_raw      # sensor_msgs/Image or CompressedImage
  camera_info: /pylon_camera_node/camera_info
  odometry: /odometry/filtered
scoring:
  horizons_s: [1.0, 2.0, 3.0]  # L2 at these times after the image stamp (paper: 1, 2, 3 s)
  failure_l2_m: 10.0           # a frame whose average point L2 is above this fails (paper)
replay:
  mode: lockstep               # lockstep | rate
  rate_factor: 1.0             # rate mode: bag time runs this many times faster than real time
  timeout_s: 60.0              # lockstep: wall seconds to wait for a frame's reasoning record
  lookahead_s: 0.1             # odometry published this far past a frame's stamp before it
  startup_timeout_s: 180.0     # offemma-graph start and discovery
  record_images: jpeg          # replay.mcap images: jpeg (CompressedImage) | raw | none
  record_jpeg_width: 960       # a JPEG is scaled down to this width, aspect kept (0: full)
camera_mount:                  # camera on base_link, for drawing paths into the image
  x: 0.3
  y: 0.0
  z: 0.7
  pitch: 0.0                   # radians, > 0 looks down
plots:
  birdseye_frames: 6
  overlay_frames: 4
