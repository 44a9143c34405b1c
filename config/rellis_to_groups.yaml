# RELLIS-3D label ontology (raw ids as stored in its label PNGs) -> the four stage-1 groups of
# OFFSEG (sky, traversable, non_traversable, obstacle) and, inside the traversable group, the
# stage-2 surface classes of config/legend.yaml. Used to train a stage-1 network on RELLIS-3D
# labels (offemma-train-segformer), to map a network that predicts RELLIS ids onto the groups
# (stage1.class_map), and to score a segmentation against a RELLIS label (offemma_segment.evaluate).
# Ids not listed (0 void and the ids RELLIS-3D leaves unused) are unknown: ignored in training
# and in scoring.
names:
  0: void
  1: dirt
  3: grass
  4: tree
  5: pole
  6: water
  7: sky
  8: vehicle
  9: object
  10: asphalt
  12: building
  15: log
  17: person
  18: fence
  19: bush
  23: concrete
  27: barrier
  31: puddle
  33: mud
  34: rubble
groups:
  sky: [7]
  traversable: [1, 3, 10, 23, 31, 33]
  non_traversable: [4, 5, 6, 12, 15, 18, 19, 27, 34]
  obstacle: [8, 9, 17]
# Stage-2 classes (legend label names) of the traversable ids.
surfaces:
  grass: [3]
  dirt_mud: [1, 33]
  puddle: [31]
  other_traversable: [10, 23]
