# The sailing game of posetsearch.envs.sailing (the paper's is not public): three actions that are
# not physically linked the way joints are. 25 bins, as the paper used for its game.
name: sailing
seed: 0
env:
  id: posetsearch.envs.sailing:SailingEnv
actions:
  bins: 25
network:
  trunk: [512, 256]
  module_hidden: [128]
agent:
  lr: 1.0e-4
  buffer_size: 1_000_000
  target_update: 1000
  learning_starts: 1000
  epsilon:
    points: [[0, 1.0], [10000, 0.1], [100000, 0.01]]
train:
  steps: 200_000
  eval_every: 50
  eval_games: 30
probe:
  runs: 3
  warmup_episodes: 350
  k: 1.5
  max_steps: 300_000
cluster:
  max_clusters: 3
  smooth: 100
