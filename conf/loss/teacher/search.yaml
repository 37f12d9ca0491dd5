# Expert iteration, shared by loss=sac and loss=ppo (binpack.objectives.teacher): decision-time
# critic search labels a share of the collected states, and the loss pulls the policy towards
# its choices.
teacher_weight: 0.0          # weight of the cross-entropy towards the teacher's actions (0 = off)
teacher_confidence: 1.0      # a label stops pulling once the policy gives it this probability (1 = plain cross-entropy)
teacher:
  policy: null               # a checkpoint (this env's) whose search labels: distillation; null: the run's own networks
  fraction: 0.25             # of each collected batch labelled
  start_frames: 500000       # no labels before (the critic must know something first)
  top_k: 3                   # binpack.modules.search.CriticLookahead options
  samples: 4
  next_candidates: 16        # Q critics only (a V critic values all the env's candidates)
  actor_weight: 0.0          # the actor's log-probability in the search's score
