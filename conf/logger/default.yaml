wandb: true                 # TorchRL WandbLogger; CSV is always on
mode: offline               # no network here
project: binpack
group: ${env.dataset}-${agent.name}
exp_name: null
log_every: 1                # collected batches between log lines
