# HalfCheetah-v5 in the paper's setting (docs/concepts.md sections 2-5, 8); docs/how-it-works.md
# ('Whose choice is each default') says which settings are the paper's text, which the
# authors' code, which ours.
name: halfcheetah
seed: 0
env:
  id: HalfCheetah-v5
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
  # The paper's warm-up reads "350 games, 15k iterations": that is Hopper's count (short
  # falling episodes). Every HalfCheetah episode runs 1000 steps, so 350 games would be 350k
  # steps, more than the guard; 15 episodes are the paper's 15k iterations.
  warmup_episodes: 15
  k: 1.5
  score_window: 10
  max_steps: 200_000
  # Replayed on the recorded runs (docs/reproducing.md), stop: joint with check_from: 10,
  # check_every: 1 and stable_checks: 4 gives the same answer after 13 episodes a run
  # (the score rule: 39-53 in the records). Not the default until it has run live on new seeds.
cluster:
  max_clusters: 6
  length: 200
  # The authors smoothed over 100 episodes of 6000-episode runs. Here every episode lasts
  # 1000 steps and a run reaches S in about 50 episodes: a window of 100 made each run's
  # series one point, its mean (the confidence check "series" needs twice the window).
  smooth: 10
reference_structures:     # Table 5 of the paper, and the body's order
  skeleton: [[bthigh, fthigh], [bshin, fshin], [bfoot, ffoot]]
  paper_q: [[bthigh, fthigh], [bshin, fshin, bfoot, ffoot]]
  paper_sigma: [[bthigh, fthigh], [bshin, fshin, bfoot, ffoot]]
