# Hopper-v5 with a budget that makes `posetsearch infer specs/quickstart.yaml` finish in
# about 5 minutes on 2 CPU cores: the paper's network, warm-up and stop rule (n = 3 runs),
# with a 30k-step guard per run and a shorter smoothing window than the paper's 100 episodes.
# specs/hopper.yaml is the paper's setting.
name: quickstart
seed: 0
env:
  id: Hopper-v5
actions:
  bins: 17
network:
  trunk: [512, 256]
  module_hidden: [128]
agent:
  algorithm: ddqn
  lr: 1.0e-4
  batch_size: 64
  buffer_size: 100_000
  target_update: 1000
  learning_starts: 1000
  epsilon:
    points: [[0, 1.0], [10000, 0.1], [100000, 0.01]]
train:
  steps: 100_000
  eval_every: 50
  eval_games: 5
probe:
  estimator: q
  runs: 3
  warmup_episodes: 350
  k: 1.5
  score_window: 20
  max_steps: 30_000
cluster:
  max_clusters: 3
  length: 100
  smooth: 50
reference_structures:
  skeleton: [[thigh_joint], [leg_joint], [foot_joint]]
