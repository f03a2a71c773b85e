# Quick end-to-end demo on the synthetic benchmark: every stage, every row, three training seeds; the pipeline took
# 3 min 58 s on an idle 2-core machine (`make demo` from a fresh clone 6 min 33 s, the install included).
# The acceptance figures use configs/synthetic/full.yaml (more scenes, rollouts and rounds).
# Settings chosen on the val split (24 scenes; bench/results/synthetic_quick_tuning.json), test read once.
# slow_work 100 instead of 300: the slow planner deliberates a third as long (about 1.5 instead of 4.5 ms per call);
# it is pure compute, so every score and query rate is the same, only the ms columns are smaller (and the demo
# faster: about 60 % of its behaviour-rollout time was that deliberation).
benchmark:
  name: synthetic
  options: {n_train: 20, n_val: 24, n_test: 24, slow_work: 100}
# token_match: the gate also sees the best per-token cosine to the buffer (the pooled cosine alone mixes the regime
# token with the glitch flag and distractors: AUC 0.86 for "the cached latent is still valid", per token 1.00).
gate: {backbone: rwkv7, d_model: 32, n_layers: 2, head_size: 16, pool_hidden: 32, dt_max: 100.0, token_match: true}
# Few scenes: a higher learning rate than the paper's 3e-4; few epochs, because 20 scenes are overfitted fast
# (val, 3 seeds: 12 epochs 72.66 +- 2.77, 25 epochs 69.03 +- 5.41, 100 epochs 55.91 +- 5.11).
sft: {lr: 0.001, epochs: 12, batch_size: 8}
# gamma = 1: the cumulative-value potential then telescopes exactly to the score (paper: "with gamma ~ 1").
# lambda_call 0.0015 (0.15 score points per slow call; default 0.001) moves the gate to fewer queries (val, 24
# scenes, 3 training seeds, 2 rounds: 0.001 -> 81.01 +- 2.59 at 67.6 % queries, 0.00125 -> 81.16 +- 1.64 at 55.9 %,
# 0.0015 -> 78.28 +- 2.34 at 40.9 %; with 3 rounds 0.0015 -> 80.61 +- 2.87 at 39.3 %; every_3 76.98 at 34 %).
rl: {gamma: 1.0, lr: 0.001, epochs: 5, batch_episodes: 24, lambda_call: 0.0015}
# More exploration than the paper's eps 0.02-0.12: the SFT gate is confident and the world is small.
behaviour: {eps_low: 0.05, eps_high: 0.2}
collect: {rollouts: 4}
train: {seeds: [0, 1, 2], algos: [grpo, ppo], rounds: 3}
eval:
  random_seeds: 3
  note: >-
    Full preset (48 training scenes, 12 GRPO rounds, 3 seeds, 80 test scenes; 32 min on 2 cores):
    SFT+GRPO 88.42 ± 0.05 at 42.7 % queries, best fixed stride 80.06, optimum 91.87 --
    asscg demo --benchmark synthetic --config configs/synthetic/full.yaml --out runs/synthetic_full train.algos=[grpo]
