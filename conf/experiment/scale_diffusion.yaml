# @package _global_
# scale + the diffusion actor's chain: act with the chain trained through (DDIM, 5 steps).
defaults:
  - scale
agent:
  diffusion:
    sampler: ddim
    sample_steps: 5
    train_steps: 5
