benchmark:
  name: nuplan_like
  options:
    simulation_frequency: 10
    cache_dir: null
    use_cache: true
    reject_background_collisions: true
    max_attempts: 8
    manifest_dir: null
    max_per_type: null
  adapter: null
  adapter_options: {}
gate:
  backbone: rwkv7
  d_model: 64
  n_layers: 2
  head_size: 16
  pool_hidden: 64
  use_buffer: true
  use_dt: true
  dropout: 0.0
  dt_max: 150.0
  backbone_kwargs: {}
  cue_mlp_dim: 0
  cue_mlp_width: 256
  buffer_proj: auto
  token_match: false
sft:
  lr: 0.001
  weight_decay: 0.01
  warmup_frac: 0.1
  label_smoothing: 0.05
  grad_clip: 1.0
  epochs: 30
  batch_size: 8
  class_balance: true
  class_balance_power: 1.0
  seed: 0
  null_last_on_tie: false
  skip_uninformative: false
  tie_break: more_calls
rl:
  algo: grpo
  gamma: 1.0
  gae_lambda: 0.95
  lambda_call: 0.001
  clip: 0.2
  rho_max: 10.0
  beta: 0.01
  eta: 0.01
  value_coef: 0.5
  lr: 0.0003
  weight_decay: 0.0
  grad_clip: 1.0
  epochs: 4
  batch_episodes: 14
  advantage: return_to_go
  group_scale: group
  norm_adv: true
  recompute_advantages: true
  seed: 0
behaviour:
  t_low: 0.9
  t_high: 1.6
  eps_low: 0.02
  eps_high: 0.12
  alpha: 1.0
runtime:
  mode: sync
  delay_frames: 0
  timeout_s: null
  max_reuse_age: null
  fault_rate: 0.0
  fault_kind: raise
  fault_delay_s: 0.0
  fault_seed: 0
collect:
  split: train
  strides:
  - 1
  - 3
  - 5
  - 10
  - 20
  - 50
  - 100
  rollouts: 4
  max_per_type: 3
  chunk: 64
train:
  seeds:
  - 0
  - 1
  - 2
  algos:
  - grpo
  - ppo
  rounds: 1
  allowed_actions: null
eval:
  split: hard20
  policies:
  - always
  - never
  - every_3
  - every_5
  - every_10
  - every_20
  - every_50
  - every_100
  - first_then_cache
  - random_uniform
  - random_matched
  - oracle
  learned:
  - sft
  - sft_ppo
  - sft_grpo
  planners:
  - expert
  - idm
  - constant_velocity
  random_seeds: 3
  max_per_type: 3
  save_episodes: false
  also_splits: []
  note: ''
  runtime: null
executor: local
workers: null
