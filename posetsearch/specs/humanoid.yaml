# Humanoid-v5 in the paper's setting (docs/concepts.md sections 2-5, 8); docs/how-it-works.md
# ('Whose choice is each default') says which settings are the paper's text, which the
# authors' code, which ours.
name: humanoid
seed: 0
env:
  id: Humanoid-v5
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
  runs: 3
  # The paper's 350 games ("15k iterations") end near step 8k on Humanoid's short falling
  # episodes, before epsilon reaches 0.1 (step 10k), so the falling epsilon alone lifted the
  # score past S. 650 episodes end at steps 21-25k (docs/how-it-works.md, whose choice).
  warmup_episodes: 650
  k: 1.5
  score_window: 20
  max_steps: 1_000_000
cluster:
  max_clusters: 6
  length: 200
  smooth: 100
reference_structures:     # Table 5 of the paper, and the body's order
  skeleton: [[abdomen_y, abdomen_z, abdomen_x], [right_hip_x, right_hip_z, right_hip_y, left_hip_x, left_hip_z, left_hip_y, right_shoulder1, right_shoulder2, left_shoulder1, left_shoulder2], [right_knee, left_knee, right_elbow, left_elbow]]
  paper_q: [[right_knee, left_knee], [right_hip_y, left_hip_y], [abdomen_x, abdomen_y, abdomen_z, right_hip_x, right_hip_z, left_hip_x, left_hip_z, right_shoulder1, right_shoulder2, left_shoulder1, left_shoulder2, right_elbow, left_elbow]]
  paper_sigma: [[right_knee, left_knee], [right_hip_y, left_hip_y], [right_hip_z, left_hip_z], [abdomen_x, abdomen_y, abdomen_z, right_hip_x, left_hip_x, right_shoulder1, right_shoulder2, left_shoulder1, left_shoulder2, right_elbow, left_elbow]]
