# Prompt templates of the OFF-EMMA planner (read by offemma_planner.planning.prompts).
# Placeholders are string.Template names ($name or ${name}); a literal dollar is $$.
# Nothing here is ever evaluated. Filled in per frame:
#   $legend        the colour legend, one line per label (config/legend.yaml)
#   $history       the ego history, one line per sample
#   $n             number of (v, c) actions to output (horizon.steps)
#   $dt            seconds each action holds (horizon.dt_s)
#   $horizon_s     n * dt
#   $answer_format [(v1, c1), (v2, c2), ..., (vn, cn)]
#   $steps         the numbered reasoning steps of the method (below), joined
# In the calls of a chained method (openemma, lightemma) also:
#   $<call>_answer the answer of an earlier call the call `uses`
#   $previous      the method's `remember` text (the previous frame's answer), or its `none`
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

# Each method: a list of steps (one call: the `user` text below with those steps), or a chain
# of calls. A call has a name, its text, whether the image goes with it (image), the earlier
# calls whose answers it is given (uses), and optionally steps. The reply of the `actions`
# call (default: the last) is parsed; its answer format is ours, so one parser serves all.
# `remember` carries one call's answer to the next frame of the same run (dropped when it is
# older than max_age_s, or time jumps back). See docs/planner.md for the sources.
methods:
  cot-sc: [scene, objects, intent, motion]
  cot: [scene, objects, intent, motion]
  zero-shot: [motion_only]

  # After OpenEMMA: scene, critical objects, intent (keep or change the previous frame's),
  # then the motion from the three descriptions and the ego history. The image goes with
  # every call, as there.
  openemma:
    remember:
      call: intent
      max_age_s: 5.0
      text: |-
        $age_s s ago your intent was: $answer
        Looking at the terrain now, do you keep that intent or change it? Say which, and
        explain your current intent.
      none: |-
        There is no earlier intent (this is the first frame of the drive). Describe the
        intent of the vehicle: follow the trail or go straight, turn left or right to pass
        an obstacle; keep its speed, slow down or speed up.
    calls:
      - name: scene
        image: true
        text: |-
          $image

          ${visual_legend}Imagine you are driving this vehicle. Describe the off-road
          scene: the terrain and its condition (grass, dirt track, mud, water, gravel,
          slope), where the drivable ground continues ahead, and anything that moves.
          Describe only; do not give driving actions.
      - name: objects
        image: true
        uses: [scene]
        text: |-
          $image

          ${visual_legend}The scene has been described as follows:
          $scene_answer

          Which elements of the scene should the vehicle pay attention to (trees, bushes,
          rocks, logs, fences, water, people, vehicles)? Name two or three, say where each
          is in the image (left, centre, right; near or far), what it is doing, and why it
          matters to the vehicle. Do not give driving actions.
      - name: intent
        image: true
        uses: [scene, objects]
        text: |-
          $image

          ${visual_legend}The scene: $scene_answer

          The critical elements: $objects_answer

          $previous
          Answer in a few sentences; do not give driving actions.
      - name: motion
        image: true
        uses: [scene, objects, intent]
        text: |-
          $image

          ${visual_legend}The scene: $scene_answer

          The critical elements: $objects_answer

          The vehicle's intent: $intent_answer

          $history_text

          Relate these numbers to what you see. Give the vehicle's driving actions for the
          next $horizon_s seconds as $n pairs of (speed m/s, curvature 1/m), one pair per
          $dt s, in exactly this format on the last line:
          $answer_format

  # After LightEMMA: a scene description (describe, do not decide), an intent from that
  # description and the ego history, then the motion from both. The image goes with every
  # call, as there.
  lightemma:
    calls:
      - name: scene
        image: true
        text: |-
          $image

          ${visual_legend}Describe what you observe: the terrain and its condition, the
          trail or drivable ground ahead, and any obstacles, water, people or vehicles.
          Describe only; do not say what the vehicle should do. Answer in one paragraph of
          plain text.
      - name: intent
        image: true
        uses: [scene]
        text: |-
          $image

          ${visual_legend}The scene is described as follows: $scene_answer

          $history_text
          Positive curvature turns left, negative turns right.

          What was the vehicle doing: speeding up (by how much), slowing down (by how
          much) or keeping its speed; turning left or right (by how much) or following the
          trail? Taking that into account, how should it drive in the next $horizon_s
          seconds: speed up, slow down or keep its speed, turn left or right or follow the
          trail, and by how much? Answer in one paragraph of plain text.
      - name: motion
        image: true
        uses: [scene, intent]
        text: |-
          $image

          ${visual_legend}The scene is described as follows: $scene_answer

          $history_text
          Positive curvature turns left, negative turns right.

          The driving intent is: $intent_answer

          Give the vehicle's driving actions for the next $horizon_s seconds as exactly $n
          pairs of (speed m/s, curvature 1/m), one pair per $dt s, that a vehicle can
          physically drive, in exactly this format and nothing else:
          $answer_format

user: |-
  $image

  $visual_legend$history_text

  $steps
