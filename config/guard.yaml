# The plan guard (offemma_planner.guard, docs/guard.md): every chain and the fused path are
# checked against the VP-Block's labels before the path is published. Names are the labels
# of legend.yaml. planner_node reads this file through its parameter guard.file.

# Labels the footprint must not touch. Puddles and mud are traversable by default (the
# legend: "drivable slowly"); add puddle and/or dirt_mud here to keep the vehicle off them.
unsafe_labels: [non_traversable, obstacle]
# Labels that say nothing about the ground: they count as unseen, like samples outside the
# image.
unseen_labels: [unknown, sky]

footprint:                 # a rectangle on base_link (RELLIS-3D Warthog, about 1.5 x 1.4 m)
  half_width_m: 0.7        # half the vehicle's width
  front_m: 0.76            # base_link to the front bumper
  margin_m: 0.2            # clearance added to the sides and the front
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
