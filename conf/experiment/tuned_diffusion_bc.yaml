# @package _global_
# tuned_diffusion + a best-fit teacher: the warm-up frames are played by the best-fit
# heuristic, and the diffusion model's denoising loss on replay actions (behaviour cloning,
# as in Diffusion-QL) pulls the chain toward the actions in the buffer, while the SAC term
# improves on them.
defaults:
  - tuned_diffusion
collector:
  init_random_frames: 8000
  warmup_policy: best_fit
loss:
  denoise_weight: 1.0
