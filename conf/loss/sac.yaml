defaults:
  - teacher@_here_: search   # loss.teacher_weight, loss.teacher.* (conf/loss/teacher/search.yaml)
  - _self_

# Discrete SAC with twin-min critics over feasible actions (binpack.objectives.PackingSACLoss).
name: sac
gamma: 0.99                 # the paper's Table II
n_steps: 1                  # the targets' horizon (binpack.objectives.n_step_transitions)
alpha_init: 0.1
target_entropy_ratio: 0.3   # target entropy = ratio * log(#feasible actions)
mask_weight: 1.0            # BCE of the mask predictor
denoise_weight: 0.0         # DDPM loss on replay actions (diffusion agent; 0 = off)
tau: 0.005                  # SoftUpdate of the target critics
