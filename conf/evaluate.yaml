# python -m binpack.evaluate policy=<heuristic | checkpoint.pt> env=<rs|cut1|cut2> [overrides]
defaults:
  - env: rs
  - _self_

policy: dbl
policy_options: {}
data:
  path: null            # a sequence file (.pt published format, .json, .npz); null: env.test_file
eval:
  num_sequences: 2000   # the papers' count, taken in file order from index 0
  batch_size: 500
  latency_decisions: 300
  progress: true
  threads: null         # torch threads of the batched pass (null: all cores); the latency pass runs on one
  out: outputs/eval/${oc.select:env.dataset,eval}-${policy_name:${policy}}
  physics:
    enabled: false
    mode: sequential
    workers: 2
    config: {}          # binpack.physics.PhysicsConfig fields, e.g. +eval.physics.config.friction=0.3

# Hydra's run dir is a scratch folder (removed at the end), and Hydra writes no .hydra record
# itself: eval.out changes only when a run completes, and then receives its results together
# with the run's .hydra record and evaluate.log (binpack.evaluate writes them).
hydra:
  run:
    dir: ${oc.env:TMPDIR,/tmp}/binpack-evaluate/${now:%Y-%m-%d_%H-%M-%S_%f}
  output_subdir: null
  job:
    chdir: false
