# @package _global_
# The tuned configuration (reported beside the paper's Table II defaults): ranked placement
# candidates with their contact / waste / height features, small fast networks, the acting
# chain equal to the training chain (DDIM), a higher actor learning rate and more updates.
# python -m binpack.train +experiment=tuned env=rs
env:
  action_mode: candidates
  num_candidates: 64
agent:
  channels: [16, 32, 32]
  embedding: 128
  hidden: 64
  critic_hidden: 128
  planes: [height, contact, waste]
optim:
  actor_lr: 3.0e-4
  alpha_lr: 3.0e-3          # with 1 update per 16 frames the temperature must adapt faster
  updates_per_batch: 16
loss:
  alpha_init: 0.05
