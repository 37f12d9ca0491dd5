# @package _global_
# scale_ppo with the diffusion actor's chain (python -m binpack.train +experiment=scale_ppo_diffusion
# agent=diffusion): DDIM 5 steps, acted and trained through. The chain acts noise-free
# (acting_noise: 0; the action is sampled from its logits), as every PPO diffusion run of the
# report did: acting with the chain's noise (1.0, stored with each transition so the ratios stay
# exact; agent_config sets record_noise for PPO) lost 1.6 to 2.5 validation points in the first
# 200k frames of fine-tuning (experiments/README.md).
defaults:
  - scale_ppo
agent:
  diffusion:
    sampler: ddim
    sample_steps: 5
    train_steps: 5
    acting_noise: 0.0
