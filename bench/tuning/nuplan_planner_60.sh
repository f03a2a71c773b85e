#!/usr/bin/env bash
# Issue 14: the 60-per-type fast planner and its val point, unattended, resumable (every labelled scene and the
# stage-(i) planner are cached under $ASSCG_CACHE; rerun the same command after an interruption).
#
# Cost measured on an idle 2-core machine (python bench/nuplan_training_cost.py, bench/results/
# nuplan_training_cost.json; two runs on 2026-12-22): labelling 4.3-4.8 s per scene expert-driven (round 0, the
# scene's expert rollout included) and 3.8-6.9 s driven by a fast planner (round 1), one core each; training
# 0.78-0.84 ms (stage i) and 1.19-1.38 ms (stage iii) per sample and epoch on 2 threads. For 840 scenes at stride 3
# (42000 samples per round), from the single-process figures: round 0 ~34 min, stage (i) 25 + 12 epochs ~29 min,
# round 1 30-48 min, stage (iii) ~17 min, the val eval ~10 min. At scale the two labelling workers slow each other
# down (round 0: 157 scenes in 663 s with 2 workers, 4.2 s per scene), so plan 3-3.5 h in all: more than one
# 3-hour session, and every session starts on a fresh machine (no cache).
#
#   bash bench/tuning/nuplan_planner_60.sh [OUT_STEM]
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${1:-/tmp/fp/v2_60}
PY=${PY:-.venv/bin/python}
mkdir -p "$(dirname "$OUT")"
$PY -m asscg.adapters.nuplan_like.fastslow.training --config configs/nuplan_like/fast_planner_v2.yaml \
    out="$OUT" max_per_type=60 workers=2 threads=2
.venv/bin/asscg eval --benchmark nuplan_like --policy never,always,first_then_cache --learned "" --planner "" \
    --split val --max-per-type 3 --out "runs/val3_$(basename "$OUT")" --executor local workers=2 \
    benchmark.adapter_options.weights="$OUT"
