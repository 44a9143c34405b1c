# The visual prompt's labels. The segmenter paints the mask with these colours; the planner
# copies each colour's meaning into the prompt. `group` is the stage-1 (OFFSEG) class the
# label belongs to; stage 2 splits the traversable group into grass, dirt/mud and puddle.
labels:
  - id: 0
    name: unknown
    color: [0, 0, 0]
    group: null
    colour_name: black
    meaning: ''
  - id: 1
    name: sky
    color: [70, 130, 255]
    group: sky
    colour_name: blue
    meaning: Sky, above the horizon; ignore it for driving.
  - id: 2
    name: grass
    color: [0, 190, 0]
    group: traversable
    colour_name: green
    meaning: Grass, drivable at moderate speed.
  - id: 3
    name: dirt_mud
    color: [150, 90, 30]
    group: traversable
    colour_name: brown
    meaning: Dirt or mud track, the preferred surface to drive on.
  - id: 4
    name: puddle
    color: [0, 230, 230]
    group: traversable
    colour_name: cyan
    meaning: Puddle or shallow water, drivable slowly; avoid if there is a dry way around.
  - id: 5
    name: other_traversable
    color: [200, 200, 200]
    group: traversable
    colour_name: light grey
    meaning: Other drivable ground (gravel, concrete, asphalt).
  - id: 6
    name: non_traversable
    color: [140, 0, 200]
    group: non_traversable
    colour_name: purple
    meaning: Trees, bushes, deep water, buildings, fences or rubble; do not drive into it.
  - id: 7
    name: obstacle
    color: [255, 0, 0]
    group: obstacle
    colour_name: red
    meaning: An obstacle such as a person, a vehicle or an object; keep clear and slow down.
