# The one-minute first run: the toy environment shipped in the package, whose action
# dimensions have a known order of importance (`lead` decides most of the reward, `follow`
# must copy it, `minor` matters little), with a small network, 11 bins and a short stage 1.
# Inference should put {lead} alone on top. The real job is `posetsearch infer
# specs/quickstart.yaml` (Hopper-v5 at the paper's setting).
name: tiny
seed: 0
env:
  id: posetsearch.envs.toy:ToyOrderEnv
actions:
  bins: 11
network:
  trunk: [64]
  module_hidden: [32]
agent:
  lr: 1.0e-3
  learning_starts: 300
  buffer_size: 20_000
  target_update: 250
  epsilon: {decay_steps: 2000}
train:
  steps: 20_000
  eval_every: 20
  eval_games: 5
probe:
  runs: 3
  warmup_episodes: 20
  k: 1.5
  score_window: 10
  max_steps: 5000
cluster:
  smooth: 10
  length: 50
  max_clusters: 3
