# Walker2d-v5 in the paper's setting (docs/concepts.md sections 2-5, 8); docs/how-it-works.md
# ('Whose choice is each default') says which settings are the paper's text, which the
# authors' code, which ours.
name: walker
seed: 0
env:
  id: Walker2d-v5
actions:
  bins: 17
network:
  trunk: [512, 256]
  module_hidden: [128]
agent:
  # algorithm: ddqn by default; probe.estimator sigma makes stage 1 noisy-ddqn
  lr: 1.0e-4
  gamma: 0.99
  batch_size: 64
  buffer_size: 1_000_000
  target_update: 1000
  learning_starts: 1000
  epsilon:
    points: [[0, 1.0], [10000, 0.1], [100000, 0.01]]
  noisy_epsilon: {start: 0.1, end: 0.01, decay_steps: 10000}  # u_sigma runs (noisy-ddqn)
  grad_clip: 10.0            # the authors ran none; docs/how-it-works.md: clipping kept the paper's answer
  bootstrap_truncation: true # ours (docs/concepts.md section 3); the authors stored time limits as terminal
train:
  steps: 1_000_000
  eval_every: 50
  eval_games: 30
probe:
  estimator: q
  # Ours, from the runs (docs/reproducing.md): the paper's 3 put both hips alone on top in 2
  # of 5 Walker2d-v5 seeds, 6 (the same runs and three more) in 4 of 5
  runs: 6
  warmup_episodes: 350
  k: 1.5
  score_window: 20
  # Ours, from the runs (docs/reproducing.md): the earlier 200k guard ended 12 of 15 u_q runs
  # before S; under 500k, 14 runs reached S at 63,919-488,228 steps and one would have ended
  # at the guard: it went on under 1M and reached S at 514,437. 1M leaves 1.9x over it.
  max_steps: 1_000_000
cluster:
  max_clusters: 6
  length: 200
  smooth: 100
reference_structures:     # Table 5 of the paper, and the body's order
  skeleton: [[thigh_joint, thigh_left_joint], [leg_joint, leg_left_joint], [foot_joint, foot_left_joint]]
  paper_q: [[thigh_joint, thigh_left_joint], [leg_joint, leg_left_joint], [foot_joint, foot_left_joint]]
  paper_sigma: [[thigh_left_joint], [thigh_joint], [leg_left_joint, foot_joint], [foot_left_joint, leg_joint]]
