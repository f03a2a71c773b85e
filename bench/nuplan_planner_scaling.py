"""Scaling of the nuplan_like fast planner with its training data (issue 14 item 1): one table, one plot.

Each row is a trained planner (its checkpoint JSON records the training config, the samples, the wall time of
each labelling round and of training) and the ``asscg eval`` run that scored it on ``val`` under the fixed
schedules ``never`` (the fast planner alone), ``always`` (always-Query) and ``first_then_cache``::

    asscg eval --benchmark nuplan_like --policy never,always,first_then_cache --learned "" --planner "" \\
        --split val --max-per-type 3 --out runs/val3_fp15 --executor local workers=2 \\
        benchmark.adapter_options.weights=/tmp/fp/v2_15

    python bench/nuplan_planner_scaling.py --row /tmp/fp/v2_3:runs/val3_fp3 --row /tmp/fp/v2_15:runs/val3_fp15 \\
        --out bench/results/nuplan_planner_scaling.json --plot docs/figures/nuplan_planner_scaling.png

A row's label is its ``max_per_type`` (training scenes per type). Rows of different evaluation splits or scene
counts are refused: the table compares like with like.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from asscg.core.io import atomic_write_json  # noqa: E402

SCHEDULES = ("never", "always", "first_then_cache")


def _read_json(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SystemExit(f"nuplan_planner_scaling: no {what} at {path}") from None


def row(weights: str, run_dir: str) -> dict:
    """One table row from a checkpoint stem and the eval run that scored it."""
    meta = _read_json(Path(f"{weights}.json"), "checkpoint metadata")
    res = _read_json(Path(run_dir) / "results.json", "results.json")
    cfg, stats = meta.get("train_config", {}), meta.get("train_stats", {})
    rows = {r["policy"]: r for r in res["rows"]}
    missing = [s for s in SCHEDULES if s not in rows]
    if missing:
        raise SystemExit(f"nuplan_planner_scaling: {run_dir}/results.json has no row {missing}")
    rounds = stats.get("rounds", [])
    # the selection the eval ran with: its adapter option, else the one the weights record (the adapter's default)
    run_cfg = yaml.safe_load((Path(run_dir) / "config.yaml").read_text()) if (Path(run_dir) / "config.yaml").is_file() \
        else {}
    options = ((run_cfg or {}).get("benchmark") or {}).get("adapter_options") or {}
    selection = options.get("mode_selection") or cfg.get("mode_selection", "learned")
    out = {"weights": str(weights), "run": str(run_dir), "scenes_per_type": cfg.get("max_per_type"),
           "mode_selection": selection,
           "feature_version": cfg.get("feature_version", 1), "slow_budget": cfg.get("slow_budget"),
           "dagger_rounds": cfg.get("dagger_rounds"), "samples": stats.get("samples"),
           "data_mib": round(sum(r.get("bytes", 0) for r in rounds) / 2**20, 1) if rounds else None,
           # wall of the run that wrote the checkpoint from the end of round 0; a resumed run counts only its part
           "rounds": rounds, "train_s": stats.get("train_s"),
           "ade_null_m": stats.get("ade_null_m"), "ade_guided_m": stats.get("ade_guided_m"),
           "split": res["split"], "n_scenes": rows["never"]["n_scenes"]}
    for s in SCHEDULES:
        out[s] = rows[s]["score"]
        out[f"{s}_per_type"] = rows[s].get("per_type", {})
        out[f"{s}_failed"] = rows[s].get("n_failed", 0)
    out["always_minus_never"] = out["always"] - out["never"]
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--row", action="append", required=True, help="WEIGHTS_STEM:EVAL_RUN_DIR (repeat)")
    ap.add_argument("--out", default="bench/results/nuplan_planner_scaling.json")
    ap.add_argument("--plot", default=None, help="PNG of val score against training scenes per type")
    args = ap.parse_args(argv)
    rows = []
    for spec in args.row:
        weights, sep, run_dir = spec.rpartition(":")
        if not sep or not weights:
            raise SystemExit(f"nuplan_planner_scaling: --row must be WEIGHTS_STEM:EVAL_RUN_DIR, got {spec!r}")
        rows.append(row(weights, run_dir))
    kinds = {(r["split"], r["n_scenes"]) for r in rows}
    if len(kinds) > 1:
        raise SystemExit(f"nuplan_planner_scaling: rows were scored on different scene sets {sorted(kinds)}")
    rows.sort(key=lambda r: (r["mode_selection"], r["scenes_per_type"] or 0))
    print(f"| scenes/type | features | selection | samples | data MiB | never | always | first_then_cache | "
          f"always - never |  ({rows[0]['split']}, {rows[0]['n_scenes']} scenes)")
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['scenes_per_type']} | v{r['feature_version']} | {r['mode_selection']} | {r['samples']} | "
              f"{r['data_mib']} | "
              f"{r['never']:.2f} | {r['always']:.2f} | {r['first_then_cache']:.2f} | "
              f"{r['always_minus_never']:+.2f} |")
    atomic_write_json(args.out, {"what": "val score of the fast planner against its training data",
                                 "command": "python bench/nuplan_planner_scaling.py " + " ".join(
                                     f"--row {s}" for s in args.row), "rows": rows})
    print(f"wrote {args.out}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.0, 3.8))
        selections = sorted({r["mode_selection"] for r in rows})
        x_all = sorted({r["scenes_per_type"] for r in rows})
        for sel, line in zip(selections, ("-", "--")):
            part = [r for r in rows if r["mode_selection"] == sel]
            x = [r["scenes_per_type"] for r in part]
            for s, (marker, colour) in zip(SCHEDULES, (("o", "C0"), ("s", "C1"), ("^", "C2"))):
                ax.plot(x, [r[s] for r in part], marker + line, color=colour,
                        label=s if len(selections) == 1 else f"{s} ({sel})")
        ax.set_xscale("log")
        ax.minorticks_off()  # log-axis minor labels (4x10^0, ...) would clutter a 2-3 point axis
        ax.set_xticks(x_all, [str(v) for v in x_all])
        ax.set_xlabel("training scenes per type")
        ax.set_ylabel(f"score on {rows[0]['split']} ({rows[0]['n_scenes']} scenes)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2 if len(selections) > 1 else 1)
        fig.tight_layout()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
