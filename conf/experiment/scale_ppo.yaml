# @package _global_
# scale, trained on-policy: PPO (TorchRL's ClipPPOLoss + GAE) on the same actor with a
# state-value critic of the same encoder (python -m binpack.train +experiment=scale_ppo agent=categorical).
defaults:
  - scale
  - override /loss: ppo
collector:
  steps: 32
optim:
  batch_size: 1024
loss:
  epochs: 4
