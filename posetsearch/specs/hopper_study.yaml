# A small stability study on Hopper-v5 that fits 2 CPU cores in minutes: which stop
# multiplier k and how many runs n still find the structure found at the most expensive
# setting? A grid over k and n (the paper's Tables 3-4, shrunk), a smaller network and
# short stage-1 budgets. `posetsearch tune specs/hopper_study.yaml`
name: hopper_study
seed: 0
env:
  id: Hopper-v5
network:
  trunk: [128, 64]
  module_hidden: [32]
agent:
  lr: 3.0e-4
  buffer_size: 50_000
  learning_starts: 500
  epsilon:
    points: [[0, 1.0], [5000, 0.1], [50000, 0.01]]
probe:
  runs: 2
  warmup_episodes: 100
  k: 1.5
  max_steps: 12_000
cluster:
  max_clusters: 3
  smooth: 20
  length: 100
search:
  trials: 4
  objective: stability
  repeats: 2
  grid: true
  space:
    k: [1.2, 1.5]
    runs: [1, 2]
