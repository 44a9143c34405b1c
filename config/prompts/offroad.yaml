# Prompt templates of the OFF-EMMA planner (read by offemma_planner.prompts).
# Placeholders are string.Template names ($name or ${name}); a literal dollar is $$.
# Nothing here is ever evaluated. Filled in per frame:
#   $legend        the colour legend, one line per label (config/legend.yaml)
#   $history       the ego history, one line per sample
#   $n             number of (v, c) actions to output (horizon.steps)
#   $dt            seconds each action holds (horizon.dt_s)
#   $horizon_s     n * dt
#   $answer_format [(v1, c1), (v2, c2), ..., (vn, cn)]
#   $steps         the numbered reasoning steps of the method (below), joined
version: offroad-1

system: |-
  You are the motion planner of an autonomous off-road vehicle (a wheeled ground robot that
  drives on trails, grass and dirt). You look at the front camera view and the vehicle's
  recent motion, reason about the terrain, and decide how the vehicle should drive for the
  next seconds. Speeds are in metres per second (m/s, forward positive). Curvature is in
  1/metre: positive turns left, negative turns right, 0 is straight; the turning radius is
  1/|curvature|.

# What the image is, by visual_prompt mode. overlay and mask also get the legend.
image:
  overlay: |-
    The image is the front camera view with a semantic-segmentation visual prompt painted
    over it: every region is tinted with the colour of its terrain class.
  mask: |-
    The image is a semantic-segmentation mask of the front camera view: every pixel is
    painted with the colour of its terrain class.
  raw: |-
    The image is the front camera view.
  none: |-
    No image is available; plan from the ego history alone.

legend: |-
  What the colours mean:
  $legend

history: |-
  The vehicle's recent motion (oldest first, t = 0 is now):
  $history
history_incomplete: |-
  (Odometry did not cover the whole history window; earlier samples are missing.)
history_empty: |-
  No recent motion is known.
history_line: 't = $t s: speed $speed m/s, curvature $curvature 1/m'

# The reasoning steps (the paper's four CoT aspects), written for off-road driving.
step:
  scene: |-
    Scene description: briefly describe the off-road environment: the terrain (grass, dirt
    track, mud, puddles, gravel), its condition and slope, and where the drivable ground
    continues ahead.
  objects: |-
    Object description: name the elements that need attention (trees, bushes, rocks, logs,
    fences, water, people, vehicles), say where each one is in the image (left, centre,
    right; near or far), whether it moves, and how it affects the vehicle's decision.
  intent: |-
    Intention description: say what the vehicle should do next: keep going straight, turn
    to follow the trail or to pass an obstacle, slow down for rough ground or water, or stop.
  motion: |-
    Driving action prediction: combining your reasoning with the recent motion, give the
    vehicle's driving actions for the next $horizon_s seconds as $n pairs of (speed m/s,
    curvature 1/m), one pair per $dt s, in exactly this format on the last line:
    $answer_format
  motion_only: |-
    Give the vehicle's driving actions for the next $horizon_s seconds as $n pairs of
    (speed m/s, curvature 1/m), one pair per $dt s, in exactly this format and nothing else:
    $answer_format

# Which steps each method asks for, in order.
methods:
  cot-sc: [scene, objects, intent, motion]
  cot: [scene, objects, intent, motion]
  zero-shot: [motion_only]

user: |-
  $image

  $visual_legend$history_text

  $steps
