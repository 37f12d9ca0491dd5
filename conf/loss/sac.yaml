# Discrete SAC with twin-min critics over feasible actions (binpack.objectives.PackingSACLoss).
name: sac
gamma: 0.99                 # the paper's Table II
n_steps: 1                  # the targets' horizon (binpack.objectives.n_step_transitions)
alpha_init: 0.1
target_entropy_ratio: 0.3   # target entropy = ratio * log(#feasible actions)
mask_weight: 1.0            # BCE of the mask predictor
denoise_weight: 0.0         # DDPM loss on replay actions (diffusion agent; 0 = off)
tau: 0.005                  # SoftUpdate of the target critics
teacher_weight: 0.0          # expert iteration: cross-entropy towards a search teacher's actions (0 = off)
teacher_confidence: 1.0      # a label stops pulling once the policy gives it this probability (1 = plain cross-entropy)
teacher:                     # the teacher: decision-time critic search on a share of the collected states
  fraction: 0.25             # of each collected batch labelled
  start_frames: 500000       # no labels before (the critic must know something first)
  top_k: 3                   # binpack.modules.search.CriticLookahead options
  samples: 4
  next_candidates: 16
