# Cluster sweeps: `python -m binpack.train -m hydra/launcher=slurm agent.diffusion.steps=5,10,100`
# needs `pip install hydra-submitit-launcher` (the `cluster` extra).
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 8
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null
