defaults:
  - teacher@_here_: search   # loss.teacher_weight, loss.teacher.* (conf/loss/teacher/search.yaml)
  - _self_

# On-policy PPO (TorchRL's ClipPPOLoss with GAE) on the same actor and a state-value critic of
# the same encoder: the baseline of the published agents' family (ACKTR/PPO-style).
name: ppo
gamma: 0.99
lmbda: 0.95
clip_epsilon: 0.2
entropy_coeff: 0.01
critic_coeff: 0.5
loss_critic_type: smooth_l1
normalize_advantage: true
epochs: 4                   # passes over each collected batch (optim.batch_size minibatches)
