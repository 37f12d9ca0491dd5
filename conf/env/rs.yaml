# RS: every item uniform over the 64 types with sides in {2..5} (Zhao et al. 2021).
# The paper's setting: 6 orientations, centre-of-mass support.
dataset: rs
items: rs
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
test_file: data/test/rs.npz
