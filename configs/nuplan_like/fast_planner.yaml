# The committed fast planner (issue 14; asscg.adapters.nuplan_like.fastslow.training.FastTrainConfig): feature
# version 2 (16 agents, 12 lanes with the route's lanes first), 15 train scenes per type at stride 3, one
# aggregation round driven by the most probable mode, the slow planner at budget 8; evaluated with the
# safety-aware mode selection (drive_with), chosen on val. See docs/nuplan_like_fastslow.md, "Training at scale".
# python -m asscg.adapters.nuplan_like.fastslow.training --config configs/nuplan_like/fast_planner.yaml
split: train
max_per_type: 15
stride: 3
dagger_rounds: 1
epochs_i: 25
epochs_iii: 10
batch_size: 64
lr: 0.001
p_fresh: 0.55
p_stale: 0.25
p_first: 0.0
max_stale: 45
slow_budget: 8
feature_version: 2
mode_selection: learned
drive_with: safe
injection_lr_mult: 3.0
base_lr_mult_iii: 0.3
null_weight: 1.0
d_model: 64
seed: 0
workers: 2
out: configs/nuplan_like/weights/fast_planner
