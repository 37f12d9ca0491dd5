# @package _global_
# scale_diffusion with less compute per frame (about 1.45 times its frames/s on 2 AVX2 cores):
# 32 candidates, critic width 32, a 2-step training chain, and the same replay ratio in half the
# updates (batch 512). Trained against scale_diffusion from the same seeds (experiments/README.md,
# "Less compute per frame"), it makes a worse agent in equal frames and in equal time: not the tuned config.
defaults:
  - scale_diffusion
env:
  num_candidates: 32
agent:
  critic_hidden: 32
  diffusion:
    train_steps: 2
optim:
  batch_size: 512
