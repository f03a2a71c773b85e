# Quick end-to-end demo on the synthetic benchmark: every stage, every row, a few minutes on 2 CPU cores
# (511 s measured with the 2 cores shared with other jobs, load average about 5).
# The acceptance figures use configs/synthetic/full.yaml (more scenes, rounds and three training seeds).
# Settings chosen on the val split (24 scenes; bench/results/synthetic_quick_tuning.json), test read once.
benchmark:
  name: synthetic
  options: {n_train: 20, n_val: 24, n_test: 24}
# token_match: the gate also sees the best per-token cosine to the buffer (the pooled cosine alone mixes the regime
# token with the glitch flag and distractors: AUC 0.86 for "the cached latent is still valid", per token 1.00).
gate: {backbone: rwkv7, d_model: 32, n_layers: 2, head_size: 16, pool_hidden: 32, dt_max: 100.0, token_match: true}
# Few scenes: a higher learning rate than the paper's 3e-4 so that SFT converges in a few hundred steps.
sft: {lr: 0.001, epochs: 25, batch_size: 8}
# gamma = 1: the cumulative-value potential then telescopes exactly to the score (paper: "with gamma ~ 1").
# lambda_call 0.0015 (0.15 score points per slow call; default 0.001) moves the gate to fewer queries within the
# two rounds (val, 24 scenes: 0.001 -> 75 % queries, 0.0015 -> 47 %, 0.002 -> 31 % and below every_3's score,
# 0.003 -> 9 % at 57 points).
rl: {gamma: 1.0, lr: 0.001, epochs: 5, batch_episodes: 24, lambda_call: 0.0015}
# More exploration than the paper's eps 0.02-0.12: the SFT gate is confident and the world is small.
behaviour: {eps_low: 0.05, eps_high: 0.2}
collect: {rollouts: 4}
train: {seeds: [0], algos: [grpo, ppo], rounds: 2}
eval:
  random_seeds: 1
  note: >-
    Full preset (48 training scenes, 12 GRPO rounds, 3 seeds, 80 test scenes; 37 min on 2 cores; measured before
    contract v2): SFT+GRPO 87.85 ± 0.75 at 39.6 % queries, best fixed stride 80.06, optimum 91.87 --
    asscg demo --benchmark synthetic --config configs/synthetic/full.yaml --out runs/synthetic_full train.algos=[grpo]
