# navsim_like full preset: navtrain 20 seeds x 10 snapshots per scenario type; the gate's split navval 30 seeds x
# 5 snapshots 2 s apart (more rollouts, fewer correlated snapshots); navtest 6 seeds x 10 snapshots; fast 60 and
# slow 40 epochs, 2 RL rounds. Everything else as the quick preset (see its comments). Results in
# docs/navsim_like.md ("Full-preset results"). Use a scene store of its own (benchmark.options.scene_root or
# $ASSCG_NAVSIM_SCENES): a store holds one version of each split.
benchmark:
  name: navsim_like
  options:
    train_seeds: 20
    val_seeds: 30
    test_seeds: 6
    val_t0_frames: [10, 30, 50, 70, 90]
    fast_epochs: 60
    slow_epochs: 40
    head: mlp
    slow_kind: vit         # the end-to-end ViT slow branch the full-preset figures were made with (perceive_plan
                           # has run at the quick preset only)
    navhard_fraction: 0.33
    consistency_cue: false
gate: {backbone: mlp, d_model: 64, n_layers: 2, head_size: 16, use_buffer: false, use_dt: false, cue_mlp_dim: 24,
       cue_mlp_width: 256}
sft: {epochs: 60, batch_size: 32, lr: 0.001}
rl: {algo: grpo, gamma: 1.0, lambda_call: 0.003, advantage: outcome, epochs: 8, batch_episodes: 64, lr: 0.0003,
     beta: 0.02, group_scale: global}
behaviour: {}
collect: {strides: [1], rollouts: 8}
train: {seeds: [0], algos: [grpo], rounds: 2}
eval:
  split: navtest
  also_splits: [navhard]
  policies: [never, always, random_matched, oracle]
  learned: [sft, sft_grpo]
  planners: [pdm_closed, constant_velocity]
  random_seeds: 1
