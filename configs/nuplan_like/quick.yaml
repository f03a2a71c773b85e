# Quick end-to-end run of the closed-loop Query/Cache/Drop gate on nuplan_like (`asscg demo -b nuplan_like`):
# fixed-schedule rollouts on the first training scene of each type -> SFT labels -> SFT -> behaviour rollouts with
# the entropy-shaped policy -> offline GRPO and PPO -> evaluation on the first hard20 scene of each type.
# A smoke-sized run of the paper's protocol (14 training scenes instead of 60 per type, one seed, one round);
# configs/nuplan_like/full.yaml is the protocol itself.
benchmark:
  name: nuplan_like
  options: {}
# The paper's gate: RWKV-7 over pooled scene tokens, cosine to the buffered guidance, log elapsed time.
gate: {backbone: rwkv7, d_model: 64, n_layers: 2, head_size: 16, pool_hidden: 64, dt_max: 150.0}
# The paper's label rule (ties -> fewest slow calls); mid.yaml and full.yaml use sft.tie_break=more_calls, chosen
# on val after this preset's figures were made (docs/nuplan_like_gate.md).
sft: {lr: 0.001, epochs: 30, batch_size: 8}
# gamma = 1: the potential-based shaping telescopes to the episode's score; lambda_call as the paper's default.
rl: {gamma: 1.0, lr: 0.0003, epochs: 4, batch_episodes: 14, lambda_call: 0.001}
collect: {split: train, max_per_type: 1, strides: [1, 3, 5, 10, 20, 50, 100], rollouts: 4}
train: {seeds: [0], algos: [grpo, ppo], rounds: 1}
eval:
  split: hard20
  max_per_type: 1
  policies: [always, never, every_3, every_5, every_10, every_20, first_then_cache, random_matched, oracle]
  planners: [expert, idm]
  random_seeds: 1
