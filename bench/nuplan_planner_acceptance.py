"""Issue 14's acceptance figures from a fixed-schedule grid and the reference rows on the same split.

Reads ``GRID/grid.parquet`` (``asscg nuplan-like grid``) and the reference rows (``expert``, ``idm``,
``constant_velocity``: a JSON with ``rows.<planner>.score`` / ``per_type``), and writes one JSON with

* the mean score per schedule and the mean of every metric component per schedule;
* per type: each schedule's mean, the best schedule (ties to the cheaper, as the grid's summary), expert's;
* the checks of the issue: Never >= 55, always-Query >= idm, both below expert - 5, no type under 10 under
  always-Query unless expert is under 30 there, always - Never >= 2, >= 4 distinct per-type bests, Never best on
  at least one type, First-then-Cache beside Never and always;
* the per-scene oracle over the fixed schedules (the ceiling a gate can reach with them).

    python bench/nuplan_planner_acceptance.py --grid runs/grid_hard20_v2 \
        --reference bench/results/nuplan_reference_hard20_nm2.json --out bench/results/nuplan_grid_hard20_v2.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from asscg.adapters.nuplan_like.tools.grid import SCHEDULES, summarize
from asscg.core.data import read_table
from asscg.core.io import atomic_write_json


def acceptance(rows: list[dict], reference: dict) -> dict:
    summary = summarize(rows, SCHEDULES)
    overall = summary["overall"]
    comps = sorted(k for k in rows[0] if k.startswith("c_"))
    components = {s: {c[2:]: float(np.nanmean([r[c] for r in rows if r["schedule"] == s])) for c in comps}
                  for s in overall}
    ref = {p: reference["rows"][p]["score"] for p in reference["rows"]}
    ref_type = {p: reference["rows"][p]["per_type"] for p in reference["rows"]}
    per_type = {}
    for t, v in summary["per_type"].items():
        per_type[t] = {**v, "expert": ref_type["expert"][t], "idm": ref_type["idm"][t]}
    by_scene: dict[str, list[float]] = {}
    for r in rows:
        by_scene.setdefault(r["scene_id"], []).append(float(r["score"]))
    never, always, ftc = overall["never"], overall["every_1"], overall["first_then_cache"]
    low = [t for t, v in per_type.items() if v["scores"]["every_1"] < 10 and v["expert"] >= 30]
    checks = {
        "never_ge_55": never >= 55.0,
        "always_ge_idm": always >= ref["idm"],
        "both_below_expert_minus_5": max(never, always) < ref["expert"] - 5,
        "no_type_below_10_under_always": not low,
        "always_minus_never_ge_2": always - never >= 2.0,
        "distinct_best_ge_4": len(summary["distinct_best"]) >= 4,
        "never_best_on_a_type": bool(summary["never_best_types"]),
    }
    return {"n_scenes": summary["n_scenes"], "overall": overall, "components": components,
            "reference": ref, "always_minus_never": always - never,
            "first_then_cache": {"score": ftc, "minus_never": ftc - never, "minus_always": ftc - always},
            "oracle_over_schedules": float(np.mean([max(v) for v in by_scene.values()])),
            "distinct_best": summary["distinct_best"], "never_best_types": summary["never_best_types"],
            "types_below_10_under_always": low, "checks": checks, "per_type": per_type}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=Path, required=True, help="grid folder (asscg nuplan-like grid --out)")
    ap.add_argument("--reference", type=Path, required=True, help="reference rows JSON of the same split")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--command", default="", help="the grid's command, recorded in the output")
    a = ap.parse_args()
    res = acceptance(read_table(a.grid / "grid.parquet"), json.loads(a.reference.read_text()))
    res["grid_config"] = json.loads((a.grid / "grid_config.json").read_text())
    res["command"] = a.command
    atomic_write_json(a.out, res)
    print(json.dumps({k: res[k] for k in ("n_scenes", "overall", "reference", "always_minus_never",
                                          "first_then_cache", "oracle_over_schedules", "distinct_best",
                                          "never_best_types", "types_below_10_under_always", "checks")}, indent=1))
    for t, v in res["per_type"].items():
        s = v["scores"]
        print(f"{t:56s} never {s['never']:6.2f} ftc {s['first_then_cache']:6.2f} always {s['every_1']:6.2f} "
              f"best {v['best_schedule']:9s} {v['best_score']:6.2f} idm {v['idm']:6.2f} expert {v['expert']:6.2f}")


if __name__ == "__main__":
    main()
