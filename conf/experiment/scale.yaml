# @package _global_
# The learner at scale (python -m binpack.train +experiment=scale agent=categorical env=rs):
# ranked placement candidates with their per-candidate features and the best-fit prior on the
# logits, networks small enough for thousands of frames per second on 2 CPU cores, hundreds of
# batched envs, a 1,000,000-transition compact replay at one sampled transition per frame,
# large-batch updates and n-step targets. The search teacher (loss.teacher_weight=1: from 500,000
# frames decision-time critic search labels a quarter of the states and the actor is also trained
# towards its choices) is off: it costs a third of the throughput, and in the runs it was tried the
# actor collapsed onto best fit's decisions (experiments/README.md). scale_diffusion adds the chain.
env:
  action_mode: candidates
  num_candidates: 64
agent:
  channels: [16, 32]
  embedding: 128
  hidden: 32
  critic_hidden: 64
  shared_critic_encoder: true
  planes: []
  prior_scale: 20.0
collector:
  envs: 256
  steps: 8
  total_frames: 1500000
  init_frames: 10000
optim:
  batch_size: 256
  replay_ratio: 1.0
  actor_lr: 3.0e-4
  critic_lr: 5.0e-4
  alpha_lr: 3.0e-3
replay:
  size: 1000000
loss:
  n_steps: 3
  alpha_init: 0.05
validation:
  every_frames: 100000
checkpoint:
  every_updates: 5000
