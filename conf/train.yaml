# python -m binpack.train [env=rs|cut1|cut2] [agent=diffusion|categorical] [overrides]
defaults:
  - env: rs
  - agent: diffusion
  - loss: sac
  - optim: paper
  - collector: default
  - replay: default
  - logger: default
  - _self_

env:
  reward_scale: 10.0        # as Zhao et al.: returns of order 10 condition the critics well

seed: 0
threads: 2                  # torch threads of the learner
device: cpu                 # torch device of the networks, losses and replay storage (cuda: a GPU)
precision: float32          # the learner's arithmetic: float32 | bfloat16 (torch.autocast; output layers stay float32)
progress_bar: true          # tqdm on the terminal (progress lines also go to train.log)
resume: true                # continue from the run folder's checkpoint.pt when present
init_from: null             # a checkpoint whose actor and critic weights start a new run (fine-tuning; not its optimisers or frames)
validation:
  every_frames: 20000
  num_sequences: 100        # generated with the training generator at a held-out seed
  seed: 7777
  items: null               # a sequence file to validate on instead (set it when env.items is a file:
                            # otherwise validation plays that file's first sequences, which training plays too)
checkpoint:
  every_updates: 1000
  every_minutes: 5          # also by wall time, so a short run is never without a checkpoint
final_evaluation:
  num_sequences: 0          # > 0: evaluate the final policy on the env's test file
  latency_decisions: 200

hydra:
  run:
    dir: outputs/train/${oc.select:env.dataset,run}-${agent.name}-${now:%Y%m%d-%H%M%S}  # a preset without dataset: run-...
  sweep:
    dir: multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
