# One wandb run per training run (each job of a multirun too), finished when the run ends, with
# the resolved config as its hyper-parameters; files in <run folder>/wandb, CSV in <run folder>/logs.
wandb: true                 # TorchRL WandbLogger; CSV is always on
mode: offline               # no network here (`wandb sync <run folder>/wandb/offline-run-*` uploads)
project: binpack
group: ${oc.select:env.dataset,run}-${agent.name}   # single runs; a multirun's jobs share one group, the sweep folder's name
exp_name: null              # wandb run name; null: the run folder's name (a multirun job's number)
log_every: 1                # collected batches between log lines
