# The documented train/test split of the vendored CMU trials, by trial: no trial has frames on
# both sides. Motion types as in voxpose_core/data/mocap/bvh_index.tsv.
#
# The only turning walk ("09_12", "navigate: walk forward, backward, sideways", 16 s) is kept for
# testing, as the paper tests on spiral walking; the training set covers headings with the
# turning parts of "01_01" ("forward jumps, turn around") and with every training trial rendered
# again, turned about the vertical (synth --yaw), yaw_copies times at evenly spread angles with a
# seeded jitter of up to a quarter step.
format: voxpose-split/1
fps: 30
cameras: 6
train:
  walk:  ["05_01", "06_01", "07_01", "07_02", "07_03", "07_04", "10_04", "12_01", "12_02", "131_01"]
  run:   ["09_01", "09_02", "09_03", "09_04", "09_05", "09_06", "09_07", "09_08"]
  jump:  ["01_01", "13_11", "13_13", "13_32", "13_39", "13_40", "16_01", "131_03"]
test:
  walk:  ["07_06", "07_12", "12_03", "131_02"]
  run:   ["09_09", "09_10", "09_11"]
  jump:  ["13_41", "13_42", "16_02"]
  turn:  ["09_12"]
# Subject heights (metres) drawn per training trial, seeded; test trials use 1.75.
train_heights: [1.60, 1.95]
test_height: 1.75
yaw_copies: 3
seed: 2006
