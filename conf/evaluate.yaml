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
  out: outputs/eval/${env.dataset}-${policy_name:${policy}}
  physics:
    enabled: false
    mode: sequential
    workers: 2

hydra:
  run:
    dir: ${eval.out}
  output_subdir: .hydra
  job:
    chdir: false
