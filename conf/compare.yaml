# python -m binpack.compare setting=<paper|zhao|zhao2> [policies=[dbl,hm]] [datasets=[rs]]
defaults:
  - _self_

policies: [dbl, hm, online_bph, boundary_rule, lsah, macs, best_fit, first_fit, random]
datasets: [rs, cut1, cut2]
setting: paper
settings:
  paper: {orientations: 6, support: com}
  zhao: {orientations: 1, support: zhao}
  zhao2: {orientations: 2, support: zhao}
eval:
  num_sequences: 2000
  batch_size: 500
  latency_decisions: 300
  progress: false
  threads: null         # torch threads of the batched passes (null: all cores)
runs_dir: outputs/compare/${setting}   # one evaluate folder per (dataset, policy); reused when complete
out: ${runs_dir}                        # the table and the collected summaries (the report's: out=experiments/results/<setting>)

hydra:
  run:
    dir: ${runs_dir}
  output_subdir: null
  job:
    chdir: false
