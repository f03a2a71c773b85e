# The first planner (feature version 1, 3 scenes per type; the default until issue 14), kept for the figures made on it.
# Fast-planner training (asscg.adapters.nuplan_like.fastslow.training.FastTrainConfig).
# python -m asscg.adapters.nuplan_like.fastslow.training --config configs/nuplan_like/fast_planner_v1_3.yaml
split: train
max_per_type: 3
stride: 3
dagger_rounds: 1
epochs_i: 25
epochs_iii: 30
batch_size: 64
lr: 0.001
p_fresh: 0.55
p_stale: 0.25
p_first: 0.0
max_stale: 45
slow_budget: 2
feature_version: 1
injection_lr_mult: 3.0
base_lr_mult_iii: 0.3
null_weight: 1.0
d_model: 64
seed: 0
out: configs/nuplan_like/weights/candidates/fast_planner_v1_3
