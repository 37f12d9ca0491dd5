# TorchRL collection: `workers` collectors (one process each when > 1: MultiSyncCollector), each
# stepping one batched PackingEnv of `envs` bins for `steps` steps per batch, so a batch holds
# workers * envs * steps frames. backend: local | ray (TorchRL's RayCollector; `distributed` extra).
backend: local
workers: 1
envs: 16
steps: 16
total_frames: 100000        # the paper: 1,000 epochs of at most 100 steps
init_frames: 2000           # transitions stored before the first SAC update
