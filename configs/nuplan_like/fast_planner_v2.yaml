# Fast-planner training at scale (issue 14; asscg.adapters.nuplan_like.fastslow.training.FastTrainConfig):
# feature version 2 (16 agents, 12 lanes with the route's lanes first), the slow planner at budget 8 (slow/fast
# cost >= 5x), 15 scenes per type (scale with max_per_type=3|15|60). Not the default planner yet: see
# docs/nuplan_like_fastslow.md, "Training at scale".
# python -m asscg.adapters.nuplan_like.fastslow.training --config configs/nuplan_like/fast_planner_v2.yaml out=STEM
split: train
max_per_type: 15
stride: 3
dagger_rounds: 1
epochs_i: 25
# stage (iii) epochs scale down with the data (3 per type: 30 epochs of 4200 samples = 1950 steps; 15 per type:
# 10 epochs of 21000 samples = 3280 steps), so it fits one session of 2 cores
epochs_iii: 10
batch_size: 64
lr: 0.001
p_fresh: 0.55
p_stale: 0.25
p_first: 0.0
max_stale: 45
slow_budget: 8
feature_version: 2
# the planner drives (aggregation rounds, evaluation) with the safety-aware choice among its modes; the committed
# 3- and 15-per-type candidates were trained before this line (mode_selection: learned drove their round 1)
mode_selection: safe
injection_lr_mult: 3.0
base_lr_mult_iii: 0.3
null_weight: 1.0
d_model: 64
seed: 0
out: /tmp/fp/v2_15
