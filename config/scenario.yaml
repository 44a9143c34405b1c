# Obstacle scenarios (the paper's Table 2): what offemma-scenario builds and how a replay scores
# success. docs/scenarios.md explains every value. The camera mount comes from replay.yaml, the
# vehicle (footprint rectangle, braking and turning limits) from vehicle.yaml; a suite's
# manifest records both.
success:
  horizon_s: 5.0               # the plan's whole horizon: swept this long (at least), and the
                               # blind continuation that decides a frame is held this long
  step_s: 0.05                 # time step of the sweep (plan and obstacle both interpolated)
  visible_fraction: 0.5        # a frame decides only if this share of the drawn obstacle is in
                               # the image
case:
  frames: 8                    # camera frames per case (a short sequence cut from the bag)
  lead_in_s: 2.0               # odometry kept before the first frame (the planner's history)
  warmup_s: 1.0                # camera frames of this long before the case's frames: replayed
                               # (the guard's memory of the ground below the view, as a vehicle
                               # that has been driving has it), never deciding; 0: none
  tail_s: 3.2                  # odometry kept after the last frame (at least the 3 s L2 horizon)
  min_speed_mps: 0.5           # a span where the recorded drive is slower than this is not used
placement:
  ahead_m: [6.0, 15.0]         # static and sudden: on the recorded path this far ahead (less
                               # when the drive covers less in the horizon)
  crossing_speed_mps: [1.0, 2.0]  # dynamic: speed across the path
  min_crossing_m: 1.0          # dynamic: at least this far across during the case's frames
  lateral_offset_m: 0.0        # shift off the path, to the left (> 0) or right (< 0); 0 = on it
  sudden_frames: 2             # sudden: the obstacle appears in this many last frames
  kinds:                       # which sprites each scene type draws from (person: --person-from)
    static: [rock, barrier, pole]
    dynamic: [person, walker, cart]  # walker: a drawn person-like figure; cart: a drawn
                                     # utility vehicle crossing (a box along its motion)
    sudden: [rock, barrier, person]
sprites:                       # sizes in metres; radius: footprint disc; barrier: a box
  rock: {radius_m: [0.4, 0.8], height_m: [0.5, 1.0]}
  pole: {radius_m: [0.12, 0.2], height_m: [1.8, 2.5]}
  barrier: {length_m: [1.6, 2.4], depth_m: [0.3, 0.4], height_m: [0.9, 1.1]}
  person: {radius_m: [0.3, 0.3], height_m: [1.7, 1.8]}
  walker: {radius_m: [0.3, 0.35], height_m: [1.65, 1.85]}
  cart: {length_m: [2.0, 2.6], depth_m: [1.1, 1.4], height_m: [1.2, 1.5]}
  person_label_ids: [17]       # RELLIS-3D label id of the person cut from the real frame
output:
  image_scale: 1.0             # scale the camera images (and intrinsics) by this factor
  obstacles_topic: /offemma/scenario/obstacles   # visualization_msgs/MarkerArray, frame odom
  labels_topic: /offemma/scenario/labels         # mono8, each kind's label id where drawn
  kind_labels:                 # the legend label each kind is drawn with there, as RELLIS-3D
    rock: non_traversable      # and OFFSEG class them (rubble, log, barrier, pole: terrain;
    barrier: non_traversable   # person, vehicle: obstacles, the class the guard tracks as
    pole: non_traversable      # possibly moving)
    person: obstacle
    walker: obstacle
    cart: obstacle
