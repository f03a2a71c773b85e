#!/bin/bash
# Tuning runs of the quick synthetic preset on the VAL split, 3 training seeds (bench/results/synthetic_quick_tuning.json).
#
#   bench/tuning/synthetic_quick.sh base NAME [overrides]       full pipeline on val (GRPO only): schedules, SFT, RL
#   bench/tuning/synthetic_quick.sh sft  NAME FROM [overrides]  SFT only, reusing FROM's fixed-schedule logs
#   bench/tuning/synthetic_quick.sh rl   NAME FROM [overrides]  RL only, reusing FROM's schedules and SFT gates
#
# Runs live in ${TUNE_DIR:-/tmp/tune}/NAME; each prints "ROW policy mean std query% [per-seed scores] [per-seed query%]".
set -euo pipefail
mode=$1; name=$2; shift 2
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
T=${TUNE_DIR:-/tmp/tune}; D=$T/$name
CFG=(--benchmark synthetic -c "$ROOT/configs/synthetic/quick.yaml" --out "$D")
SEEDS=('train.seeds=[0,1,2]' 'train.algos=[grpo]')
reuse() {  # copy the stages of run $1 that this run keeps: their outputs and the record of their configs
  mkdir -p "$D/logs" "$D/models"
  cp -r "$T/$1/logs/schedules" "$D/logs/"; cp "$T/$1/stages.json" "$T/$1/config.yaml" "$D/"
}
cd "$ROOT"
rm -rf "$D"
case $mode in
  base) asscg demo "${CFG[@]}" eval.split=val "${SEEDS[@]}" "$@"; learned=sft_grpo ;;
  sft)  from=$1; shift; reuse "$from"
        asscg train-sft "${CFG[@]}" --force "${SEEDS[@]}" "$@"; learned=sft ;;
  rl)   from=$1; shift; reuse "$from"; cp "$T/$from"/models/sft_seed* "$D/models/"
        asscg train-rl "${CFG[@]}" --force "${SEEDS[@]}" "$@"; learned=sft_grpo ;;
  *) echo "mode must be base, sft or rl, got '$mode'" >&2; exit 2 ;;
esac
asscg eval "${CFG[@]}" "${SEEDS[@]}" eval.split=val 'eval.policies=[every_3]' "eval.learned=[$learned]" "$@"
python3 - "$D/results.json" <<'PY'
import json, sys
for r in json.load(open(sys.argv[1]))["rows"]:
    print("ROW", r["policy"], round(r["score"], 2), round(r["score_std"], 2), round(100 * r["query_rate"], 1),
          [round(x, 2) for x in r.get("seed_scores", [])], [round(100 * x, 1) for x in r.get("seed_query_rates", [])])
PY
