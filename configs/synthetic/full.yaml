# The synthetic acceptance run: three training seeds, twelve collect -> train rounds of GRPO.
#   asscg demo --benchmark synthetic --config configs/synthetic/full.yaml --out runs/synthetic_full
benchmark:
  name: synthetic
  options: {n_train: 48, n_val: 16, n_test: 80}
# token_match: the gate also sees the best per-token cosine to the buffer (the pooled cosine alone mixes the regime
# token with the glitch flag and distractors: AUC 0.86 for "the cached latent is still valid", per token 1.00).
gate: {backbone: rwkv7, d_model: 32, n_layers: 2, head_size: 16, pool_hidden: 32, dt_max: 100.0, token_match: true}
sft: {lr: 0.001, epochs: 40, batch_size: 8}
rl: {gamma: 1.0, lr: 0.001, epochs: 8, batch_episodes: 32}
behaviour: {eps_low: 0.05, eps_high: 0.2}
collect: {rollouts: 8}
train: {seeds: [0, 1, 2], algos: [grpo, ppo], rounds: 12}
eval: {random_seeds: 3}
