# The closed-loop gate's protocol at the scale one 3-hour session of a 2-core machine allows (issue 15):
#   asscg demo --benchmark nuplan_like --config configs/nuplan_like/mid.yaml --out runs/nuplan_mid
# full.yaml's stages and rows with 3 training scenes per type (42; the paper used 60), 3 training seeds, one RL
# round (GRPO and PPO train on the same round-0 rollouts of each seed's SFT gate), and evaluation on the first 3
# hard20 scenes of each type (42 of the 280). Settings are the full preset's, none tuned on hard20.
benchmark:
  name: nuplan_like
  options: {}
gate: {backbone: rwkv7, d_model: 64, n_layers: 2, head_size: 16, pool_hidden: 64, dt_max: 150.0}
# A tie for a training scene's best score takes the schedule with the most slow calls, not the fewest: chosen on
# val (bench/results/nuplan_gate_val_labels.json: SFT+GRPO 82.96 against 81.30 with the paper's rule, which
# labels every tie Never). RL's call penalty then prunes the calls.
sft: {lr: 0.001, epochs: 30, batch_size: 8, tie_break: more_calls}
rl: {gamma: 1.0, lr: 0.0003, epochs: 4, batch_episodes: 14, lambda_call: 0.001}
collect: {split: train, max_per_type: 3, strides: [1, 3, 5, 10, 20, 50, 100], rollouts: 4}
train: {seeds: [0, 1, 2], algos: [grpo, ppo], rounds: 1}
eval:
  split: hard20
  max_per_type: 3
  policies: [always, never, every_3, every_5, every_10, every_20, every_50, every_100, first_then_cache,
             random_uniform, random_matched, oracle]
  planners: [expert, idm, constant_velocity]
  random_seeds: 3
