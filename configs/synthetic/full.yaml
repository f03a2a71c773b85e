# The synthetic acceptance run: three training seeds, eight collect -> train rounds of GRPO.
#   asscg demo --benchmark synthetic --config configs/synthetic/full.yaml --out runs/synthetic_full
benchmark:
  name: synthetic
  options: {n_train: 48, n_val: 16, n_test: 80}
gate: {backbone: rwkv7, d_model: 32, n_layers: 2, head_size: 16, pool_hidden: 32, dt_max: 100.0}
sft: {lr: 0.001, epochs: 40, batch_size: 8}
rl: {gamma: 1.0, lr: 0.001, epochs: 8, batch_episodes: 32}
behaviour: {eps_low: 0.05, eps_high: 0.2}
collect: {rollouts: 8}
train: {seeds: [0, 1, 2], algos: [grpo, ppo], rounds: 8}
eval: {random_seeds: 3}
