name: halfcheetah
seed: 0
device: auto
executor: local
ray_address: null
env:
  id: HalfCheetah-v5
  kwargs: {}
  max_episode_steps: null
actions:
  bins: 17
  names: auto
network:
  trunk:
  - 512
  - 256
  module_hidden:
  - 128
  noisy_sigma0: 0.4
  noisy_trunk: false
  noisy_bias: false
  module_bias: true
  layer_norm: false
  dueling: false
agent:
  algorithm: ddqn
  lr: 0.0001
  gamma: 0.99
  batch_size: 64
  buffer_size: 1000000
  target_update: 1000
  learning_starts: 1000
  train_every: 1
  exploration: epsilon
  epsilon:
    start: 1.0
    end: 0.05
    decay_steps: 50000
    points:
    - - 0
      - 1.0
    - - 10000
      - 0.1
    - - 100000
      - 0.01
  noisy_epsilon:
    start: 0.1
    end: 0.01
    decay_steps: 10000
    points: null
  gaussian_std: 0.2
  target_reduction: module
  loss: mse
  grad_clip: 10.0
  bootstrap_truncation: true
  engine: auto
  compile: none
train:
  steps: 1000000
  eval_every: 50
  eval_games: 30
  eval_max_steps: 10000
  threads: 1
  checkpoint_minutes: 5.0
probe:
  estimator: q
  q_statistic: std
  sigma_statistic: layers
  sigma_orientation: highest-on-top
  runs: 3
  max_runs: null
  warmup_episodes: 15
  k: 1.5
  score_window: 10
  max_steps: 200000
  stop: score
  check_every: 10
  stable_checks: 3
  check_from: null
  episodes: null
  settle_episodes: 100
  settle_every: 10
  checkpoint_every: 50
  checkpoint_minutes: 5.0
cluster:
  max_clusters: 6
  length: 200
  smooth: 10
  align: progress
  episodes: null
  elbow: knee
  knee_min: 0.1
  one_per_level: false
  explained: 0.8
  split_ratio: 0.2
  normalise: none
  bootstrap: 30
  settling: 10
  min_spread: 0.01
  separation: replicates
  separation_level: 0.05
log:
  tensorboard: false
  every: 1000
search: null
reference_structures:
  skeleton:
  - - bthigh
    - fthigh
  - - bshin
    - fshin
  - - bfoot
    - ffoot
  paper_q:
  - - bthigh
    - fthigh
  - - bshin
    - fshin
    - bfoot
    - ffoot
  paper_sigma:
  - - bthigh
    - fthigh
  - - bshin
    - fshin
    - bfoot
    - ffoot
