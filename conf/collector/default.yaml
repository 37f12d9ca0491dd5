# TorchRL collection: `workers` processes (MultiSyncCollector when > 1), each stepping
# `envs_per_worker` bins in one batched env.
workers: 1
envs_per_worker: 16
frames_per_batch: 256
total_frames: 100000        # the paper: 1,000 epochs of at most 100 steps
init_random_frames: 2000    # warm-up frames before the first update (mask-aware)
warmup_policy: random       # random | a heuristic name (e.g. best_fit) acting during the warm-up
