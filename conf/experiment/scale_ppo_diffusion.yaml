# @package _global_
# scale_ppo with the diffusion actor's chain (python -m binpack.train +experiment=scale_ppo_diffusion
# agent=diffusion): DDIM 5 steps, acted and trained through, the chain's noise stored with each
# transition so a stored action's log-probability is exact (agent_config sets record_noise for PPO).
defaults:
  - scale_ppo
agent:
  diffusion:
    sampler: ddim
    sample_steps: 5
    train_steps: 5
