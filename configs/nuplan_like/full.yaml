# The closed-loop gate's protocol on nuplan_like (paper Sections 4-5; issue 15):
#   asscg demo --benchmark nuplan_like --config configs/nuplan_like/full.yaml --out runs/nuplan_full
# fixed schedules K in {1, 3, 5, 10, 20, 50, 100} + Never on the train split -> SFT labels (per scene the best
# schedule) -> SFT -> rounds of entropy-shaped behaviour rollouts with offline GRPO and PPO -> every row on all 280
# hard20 scenes, 3 training seeds. The paper used 60 train scenes per type; this preset uses 10 (140 scenes), what
# the compute of a 2-core machine allows: its stages and their measured cost are in docs/nuplan_like.md ("The
# gate's full preset"). Every stage resumes (logs, checkpoints, evaluation episodes), so a run can span sessions
# if its folder is kept; `--executor ray` spreads it over a cluster.
# Ablation rows are the same command with overrides and their own --out, e.g. rl.lambda_call=0.002,
# train.allowed_actions=[0,1] (without Drop), "runtime={mode: delayed, delay_frames: 3}", gate.backbone=transformer.
benchmark:
  name: nuplan_like
  options: {}
# The paper's gate: RWKV-7 over pooled scene tokens, cosine to the buffered guidance, log elapsed time.
gate: {backbone: rwkv7, d_model: 64, n_layers: 2, head_size: 16, pool_hidden: 64, dt_max: 150.0}
# A tie for a training scene's best score takes the schedule with the most slow calls, not the fewest: chosen on
# val (bench/results/nuplan_gate_val_labels.json: SFT+GRPO 82.96 against 81.30 with the paper's rule, which
# labels every tie Never). RL's call penalty then prunes the calls.
sft: {lr: 0.001, epochs: 30, batch_size: 8, tie_break: more_calls}
# gamma = 1: the potential-based shaping telescopes to the episode's score; lambda_call as the paper's default.
rl: {gamma: 1.0, lr: 0.0003, epochs: 4, batch_episodes: 28, lambda_call: 0.001}
collect: {split: train, max_per_type: 10, strides: [1, 3, 5, 10, 20, 50, 100], rollouts: 4}
train: {seeds: [0, 1, 2], algos: [grpo, ppo], rounds: 2}
eval:
  split: hard20
  policies: [always, never, every_3, every_5, every_10, every_20, every_50, every_100, first_then_cache,
             random_uniform, random_matched, oracle]
  planners: [expert, idm, constant_velocity]
  random_seeds: 3
