"""The figures file of issue 17: the driving LM against the deliberative planner it was distilled from.

Reads what the measuring commands wrote and puts it into one JSON file:

* the driving LM's val figures (``asscg_driving_lm.json`` of the checkpoint, written by ``distill``):
  ``decision_agreement`` and ``parse_rate`` under the answer schema (what the local backend and ``serve-slow``
  answer) and with free decoding;
* the per-call latencies of ``bench/llm_slow_latency.py`` (isolated calls) and, from the grids, inside closed-loop
  episodes (``every_1``: the slow planner's mean compute per frame = per call);
* the fixed-schedule grid of both slow planners on the same scenes (``asscg nuplan-like grid``, one folder each):
  mean score per schedule, the difference, and per-scene always-Query pairs.

    python bench/nuplan_llm_slow.py --deliberative runs/grid_delib --language runs/grid_lm \
        --latency bench/results/nuplan_llm_latency.json --out bench/results/nuplan_llm_slow.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from asscg.adapters.nuplan_like.paths import DRIVING_LM_DIR
from asscg.adapters.nuplan_like.tools.grid import SCHEDULES
from asscg.core.data import read_table
from asscg.core.io import atomic_write_json


def _grid(folder: Path) -> tuple[list[dict], dict]:
    rows = read_table(folder / "grid.parquet")
    config = json.loads((folder / "grid_config.json").read_text())
    return rows, config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--deliberative", type=Path, required=True, help="grid folder, deliberative slow planner")
    ap.add_argument("--language", type=Path, required=True, help="grid folder, driving LM slow planner")
    ap.add_argument("--lm", type=Path, default=DRIVING_LM_DIR, help="driving LM checkpoint directory")
    ap.add_argument("--latency", type=Path, default=Path("bench/results/nuplan_llm_latency.json"))
    ap.add_argument("--out", type=Path, default=Path("bench/results/nuplan_llm_slow.json"))
    args = ap.parse_args()

    meta = json.loads((args.lm / "asscg_driving_lm.json").read_text())
    fig = meta["figures"]
    rows_d, cfg_d = _grid(args.deliberative)
    rows_l, cfg_l = _grid(args.language)
    scenes = sorted({r["scene_id"] for r in rows_d})
    if scenes != sorted({r["scene_id"] for r in rows_l}):
        raise SystemExit("the two grids hold different scenes")
    by_d = {(r["scene_id"], r["schedule"]): r for r in rows_d}
    by_l = {(r["scene_id"], r["schedule"]): r for r in rows_l}
    grid = {}
    for s in SCHEDULES:
        if not all((sc, s) in by_d and (sc, s) in by_l for sc in scenes):
            continue
        d = np.array([by_d[(sc, s)]["score"] for sc in scenes])
        lm = np.array([by_l[(sc, s)]["score"] for sc in scenes])
        grid[s] = {"deliberative": float(d.mean()), "language": float(lm.mean()),
                   "language_minus_deliberative": float(lm.mean() - d.mean()),
                   "slow_ms_per_frame_deliberative": float(np.mean([by_d[(sc, s)]["slow_ms"] for sc in scenes])),
                   "slow_ms_per_frame_language": float(np.mean([by_l[(sc, s)]["slow_ms"] for sc in scenes])),
                   "fast_ms_per_frame_language": float(np.mean([by_l[(sc, s)]["fast_ms"] for sc in scenes])),
                   "failed_language": int(sum(bool(by_l[(sc, s)]["failed"]) for sc in scenes))}
    always = grid.get("every_1", {})
    out = {
        "what": "driving LM (built-in, distilled) vs the deliberative planner: val decision figures, per-call "
                "latency, and the fixed-schedule grid of both on the same scenes",
        "command": "python bench/nuplan_llm_slow.py " + " ".join(f"--{k} {v}" for k, v in vars(args).items()),
        "driving_lm": {"dir": str(args.lm), "prompt_version": meta.get("prompt_version"),
                       "n_train_pairs": meta.get("n_train_pairs"), "distill_config": meta.get("distill_config")},
        "decision_agreement": fig["val_constrained"]["decision_agreement"],
        "parse_rate": fig["val_constrained"]["parse_rate"],
        "val_constrained": fig["val_constrained"], "val_free": fig["val"],
        "majority_agreement_val": fig.get("majority_agreement_val"),
        "latency_isolated_calls": json.loads(args.latency.read_text()) if args.latency.is_file() else None,
        "latency_in_episode_ms_per_call": {
            "deliberative": always.get("slow_ms_per_frame_deliberative"),
            "language": always.get("slow_ms_per_frame_language"),
            "fast_ms_per_frame": always.get("fast_ms_per_frame_language")},
        "grid": {"n_scenes": len(scenes), "scenes": scenes, "rows": grid,
                 "deliberative_adapter_options": cfg_d.get("adapter_options"),
                 "language_adapter_options": cfg_l.get("adapter_options")},
        "always_query_gap": always.get("language_minus_deliberative"),
    }
    atomic_write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("decision_agreement", "parse_rate", "always_query_gap")}, indent=1))
    for s, r in grid.items():
        print(f"{s:18s} deliberative {r['deliberative']:6.2f}  language {r['language']:6.2f}  "
              f"({r['language_minus_deliberative']:+.2f})")


if __name__ == "__main__":
    main()
