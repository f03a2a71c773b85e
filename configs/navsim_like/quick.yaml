# navsim_like quick preset: scenes, both branches, the binary gate (SFT + GRPO) and the navtest + navhard evaluation
# end to end on 2 CPU cores, through the one pipeline. Same settings as the old navsim_like runner (Preset "quick",
# gate.GATE_CONFIG, gate.rl_config, train_gate_sl); each line says why it differs from the core default.
benchmark:
  name: navsim_like
  options:  # NavsimLikeOptions (asscg/adapters/navsim_like/options.py); its defaults spelled out, but slow_kind
    train_seeds: 6         # navtrain 14 types x 6 rollouts x 10 snapshots (the branches' training split)
    val_seeds: 2           # navval: the gate's training split (scenes the branches never saw)
    test_seeds: 2
    fast_epochs: 30
    slow_epochs: 30
    head: mlp              # the truncated-diffusion head lost 10 PDMS at this scale (docs/navsim_like.md)
    slow_kind: perceive_plan  # (not the options' default, vit) a slow branch of another kind: learned BEV perception
                              # + PDM-Closed on what it perceived; chosen on navval (docs/navsim_like.md, issue 16)
    navhard_fraction: 0.33
    consistency_cue: false # measured: it did not help the gate
# One decision per scene: no buffer and no dt (there is nothing between scenes to reuse or age); a plain MLP
# backbone (no temporal context to carry); the fast trajectory (the first 24 cue channels) goes through a learned
# 256-d MLP before the projection; 2 narrow layers for ~280 training scenes.
gate: {backbone: mlp, d_model: 64, n_layers: 2, head_size: 16, use_buffer: false, use_dt: false, cue_mlp_dim: 24,
       cue_mlp_width: 256}
# ~280 single-decision label episodes: more epochs, larger batches and a higher learning rate than the defaults
# (20 epochs, batch 16, lr 3e-4) so SFT converges.
sft: {epochs: 60, batch_size: 32, lr: 0.001}
# gamma 1 and outcome advantages: one decision per scene, its reward is the scene's PDMS/100 - lambda_call 1[SLOW].
# lambda_call 0.003 = 0.3 PDMS points per slow call (0.01, 1 point, made GRPO drop the slow branch; chosen by
# cross-validation on navval, bench/navsim_gate_cv.py). group_scale global: one pooled RMS instead of per-scene
# std, so a scene whose branches differ by 0.1 PDMS does not weigh as much as a rescue worth 90. beta 0.02 (KL to
# the SFT gate), lr 3e-4, 8 epochs, 64 episodes per batch: the settings cross-validated with it.
rl: {algo: grpo, gamma: 1.0, lambda_call: 0.003, advantage: outcome, epochs: 8, batch_episodes: 64, lr: 0.0003,
     beta: 0.02, group_scale: global}
# behaviour: the core defaults (the paper's), as the old runner used.
behaviour: {}
# stride 1 + never = exactly the two branches (always SLOW, never FAST): the SFT label of a scene is the better
# branch, FAST on ties. 8 behaviour samples per scene (the GRPO group) instead of 10.
collect: {strides: [1], rollouts: 8}
# one training seed, GRPO only, one round (more rounds fit the ~280 gate scenes more closely and lose on navtest).
train: {seeds: [0], algos: [grpo], rounds: 1}
# The one-shot rows: never = fast branch, always = slow branch, random_matched (the sft_grpo gate's slow rate),
# oracle (per scene the better branch, privileged), the learned sft / sft_grpo, and the reference planners.
# Strides, first_then_cache and the signal triggers have no meaning for one decision per scene. Deterministic
# branches: one random seed is enough.
eval:
  split: navtest
  also_splits: [navhard]
  policies: [never, always, random_matched, oracle]
  learned: [sft, sft_grpo]
  planners: [pdm_closed, constant_velocity]
  random_seeds: 1
