# The paper's Table II: Adam, actor 1e-4, critic 5e-4, batch 64.
actor_lr: 1.0e-4
critic_lr: 5.0e-4
alpha_lr: 3.0e-4
batch_size: 64
replay_ratio: 4.0           # sampled transitions per collected frame (SAC): 16 updates of 64 per 256 frames
grad_clip: 10.0
actor_start_frames: 0       # SAC: before this many frames only the critic learns (the actor, its
                            # temperature and chain stay as initialised: with the best-fit prior, a soft best fit)
anneal_from_frames: null    # from this many frames on every learning rate decays linearly, reaching 0
                            # at collector.total_frames (null: constant)
