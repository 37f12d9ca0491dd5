# The paper's Table II: Adam, actor 1e-4, critic 5e-4, batch 64.
actor_lr: 1.0e-4
critic_lr: 5.0e-4
alpha_lr: 3.0e-4
batch_size: 64
updates_per_batch: 16       # gradient updates per collected batch
grad_clip: 10.0
