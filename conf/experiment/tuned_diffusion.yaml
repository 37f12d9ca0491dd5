# @package _global_
# tuned + the diffusion chain used to act is the one trained through (DDIM, 5 steps).
defaults:
  - tuned
agent:
  diffusion:
    sampler: ddim
    sample_steps: 5
    train_steps: 5
