# CUT-2: a full container cut into pieces, emitted in stacking-dependency order.
# The paper's setting: 6 orientations, centre-of-mass support.
dataset: cut2
items: cut2
container: [10, 10, 10]
orientations: 6
support: com
support_params:
  zhao_thresholds: [0.95, 0.85, 0.5]
  com_min_fraction: 0.0
action_mode: grid
num_candidates: 64
lookahead: 1
weights: null
load_order: false
reward_scale: 1.0
item_options: {}
test_file: data/test/cut2.npz
