#!/bin/bash
# The closed-loop gate's ablations (issue 15) on a finished main run folder, each in its own folder beside it:
#   bash bench/nuplan_gate_ablations.sh runs/nuplan_mid      # 31 minutes on 2 cores for the mid preset (beside another run)
# Training ablations copy the main folder and retrain under --force: only the stages whose settings change are
# recomputed (the fixed-schedule logs are kept; an RL-only change also keeps the SFT gates and round-0 rollouts).
# Evaluation probes run the main gates under another runtime (eval.runtime). Gather the rows with
# bench/nuplan_gate_export.py.
set -u
BASE=${1:?usage: nuplan_gate_ablations.sh RUN_DIR}
A=${ASSCG:-.venv/bin/asscg}
stamp() { echo "=== $(date +%T) $*"; }
copy() { rm -rf "$1"; cp -r "$BASE" "$1"; rm -f "$1/results.json"; }
for L in 0.0005 0.0015 0.002; do
  D=${BASE}_lam$L; copy "$D"; stamp "lambda_call $L -> $D"
  $A train-rl --out "$D" rl.lambda_call=$L "train.algos=[grpo]" --force && \
  $A eval --out "$D" --policy "" --planner "" --learned sft_grpo || echo "FAILED $D"
done
stamp "delayed probe -> ${BASE}_delay"
$A eval --config "$BASE/config.yaml" --models "$BASE" --out "${BASE}_delay" --policy always,every_5 --planner "" --learned sft_grpo \
  "eval.runtime={mode: delayed, delay_frames: 3}" || echo "FAILED delay"
stamp "async probe -> ${BASE}_async"
$A eval --config "$BASE/config.yaml" --models "$BASE" --out "${BASE}_async" --policy always,every_10 --planner "" --learned sft_grpo \
  "eval.runtime={mode: async}" || echo "FAILED async"
D=${BASE}_nodrop; copy "$D"; stamp "without Drop -> $D"
$A train-rl --out "$D" "train.allowed_actions=[0,1]" "train.algos=[grpo]" --force && \
$A eval --out "$D" --policy "" --planner "" --learned sft,sft_grpo || echo "FAILED $D"
D=${BASE}_transformer; copy "$D"; stamp "transformer -> $D"
$A train-rl --out "$D" gate.backbone=transformer "train.algos=[grpo]" --force && \
$A eval --out "$D" --policy "" --planner "" --learned sft,sft_grpo || echo "FAILED $D"
stamp done
