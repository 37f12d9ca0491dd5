# TorchRL collection: `workers` collectors (one process each when > 1: MultiSyncCollector), each
# stepping one batched PackingEnv of `envs` bins for `steps` steps per batch, so a batch holds
# workers * envs * steps frames (envs * steps with sync: false). backend: local | ray (TorchRL's
# RayCollector; `distributed` extra).
backend: local
workers: 1
sync: true                  # false (local backend): TorchRL's MultiAsyncCollector, each worker process
                            # collecting its next batch of envs * steps frames while the learner trains
                            # on the last one, acting with the learner's weights as they change (shared
                            # memory); also with workers: 1
envs: 16
steps: 16
total_frames: 100000        # the paper: 1,000 epochs of at most 100 steps
exploration: random         # random: actions sampled from the policy (every learner); deterministic:
                            # its likeliest action (a critic trained for the greedy policy, actor frozen)
init_frames: 2000           # transitions stored before the first SAC update
candidate_features: true    # candidates mode: the env computes each state's candidate features once
                            # (CandidateFeatures transform); the policy and the loss read them and
                            # the replay stores them (float16). false: recomputed at each use
# backend=ray only (binpack.distributed; the local backend ignores these):
ray_address: null           # null: start a private local Ray instance; "auto": join the cluster of
                            # `ray start` on this machine (or RAY_ADDRESS); "host:port": a head node
ray_num_cpus: null          # CPUs of the local instance (null: workers * ray_cpus_per_worker)
ray_cpus_per_worker: 1      # CPUs each collector actor reserves
ray_gpus_per_worker: null   # GPU share of each actor when device=cuda (null: 1 / workers)
ray_object_store_mb: 200    # object store of the local instance (the batches pass through it)
