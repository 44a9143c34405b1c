# The plan guard (offemma_planner.guard, docs/guard.md): every chain and the fused path are
# checked against the VP-Block's labels before the path is published. Names are the labels
# of legend.yaml. planner_node reads this file through its parameter guard.file.

# Labels the footprint must not touch. Puddles and mud are traversable by default (the
# legend: "drivable slowly"); add puddle and/or dirt_mud here to keep the vehicle off them.
unsafe_labels: [non_traversable, obstacle]
# Labels that say nothing about the ground: they count as unseen, like samples outside the
# image.
unseen_labels: [unknown, sky]

# The footprint (a rectangle on base_link, with its margin) comes from the vehicle spec, the
# one the scenario scorer and the feasible stop read too.
vehicle_file: vehicle.yaml
max_range_m: 30.0          # farther ground is unseen (a few pixels per metre at 30 m)

sampling:                  # where the footprint is sampled and looked up in the labels
  step_m: 0.25             # spacing along the path
  lateral_points: 7        # samples across the footprint, both edges included

min_unsafe_samples: 2      # unsafe samples a step needs to be unsafe (one is segmentation noise)
max_unseen_fraction: 0.5   # a step with more unseen samples than this (of its judged ones) is unseen

camera_mount:              # camera on base_link (metres, radians; pitch > 0 looks down)
  x: 0.3
  y: 0.0
  z: 0.7
  pitch: 0.0

# The bird's-eye memory (docs/guard.md, guard/memory.py): a grid around the vehicle in the
# odometry frame, so ground seen earlier (now below the view, or outside it) still counts.
memory:
  enabled: true
  size_m: 40.0             # the square's side, centred on the vehicle
  resolution_m: 0.2        # cell side
  fade_s: 10.0             # a cell not seen for this long is forgotten (unknown again)
  confidence_cap: 3        # free frames that clear a cell seen unsafe this many times
  min_unsafe_samples: 1    # unsafe samples in a cell, in one frame, that make it unsafe

# Obstacle regions tracked in the memory (guard/tracking.py) and checked where they will be.
tracking:
  enabled: true
  labels: [obstacle]       # the unsafe labels that may move (terrain does not)
  worst_case_speed_mps: 1.5   # a region not yet tracked may move this fast, any direction
  max_speed_mps: 5.0       # velocity estimates are clipped to this
  speed_uncertainty_mps: 0.3  # a tracked region grows by this speed times the time
  static_speed_mps: 0.3    # a tracked region slower than this is left to the memory
  margin_m: 0.2            # clearance added around a moving region
  gate_m: 1.5              # association distance (plus speed times the time since seen)
  min_hits: 3              # sightings before a region counts as tracked ...
  min_track_s: 0.5         # ... over at least this long
  keep_s: 3.0              # a track not seen for this long is dropped
  history: 6               # centroids the velocity is fitted to
  step_s: 0.25             # time step of the moving-obstacle check

# guard.mode=steer: the fan of feasible (speed, curvature) plans tried when no chain is safe.
steer:
  curvature_offsets: [-0.3, -0.15, -0.08, 0.08, 0.15, 0.3]   # 1/m, added to the fused plan's
  speed_factors: [1.0, 0.5]                                    # times the fused plan's speed
