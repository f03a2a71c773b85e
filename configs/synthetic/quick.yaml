# Quick end-to-end demo on the synthetic benchmark (2 CPU cores, a few minutes).
benchmark:
  name: synthetic
  options: {n_train: 48, n_val: 16, n_test: 48}
gate: {backbone: rwkv7, d_model: 32, n_layers: 2, head_size: 16, pool_hidden: 32, dt_max: 100.0}
sft: {epochs: 30, batch_size: 16}
rl: {epochs: 4, batch_episodes: 16}
collect: {rollouts: 6}
train: {seeds: [0], algos: [grpo, ppo], rounds: 2}
eval: {random_seeds: 2}
