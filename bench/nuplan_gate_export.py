"""One results file for the closed-loop gate's tables (issue 15): a run's rows plus the ablation rows of its sibling runs.

The main run's ``results.json`` gives the rows as they are (``always``, ``never``, ``every_K``, ``first_then_cache``,
the random rows, ``oracle``, the reference planners, ``sft``, ``sft_ppo``, ``sft_grpo``); each ``--ablation
NAME=RUN_DIR:ROW[:RESULTS_FILE]`` adds that run's row ``ROW`` under the name ``NAME`` (e.g. the gate trained
with another lambda_call, or the main gates evaluated with every Query delayed), with the run's overrides
against the main run's config recorded beside it. The output keeps the results.json schema, so ``asscg compare``
reads it; ``--markdown`` also prints the tables of docs/nuplan_like_gate.md.

    .venv/bin/python bench/nuplan_gate_export.py --main runs/nuplan_mid \\
        --ablation lambda_0.0005=runs/nuplan_mid_lam0005:sft_grpo ... \\
        --out bench/results/nuplan_gate_hard20_mid.json --note "..." --markdown
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from asscg.core.config import load_config, to_dict  # noqa: E402
from asscg.core.io import atomic_write_json  # noqa: E402
from asscg.core.pipeline import PipelineConfig  # noqa: E402
from asscg.core.stages import differences  # noqa: E402

ORDER = ("expert", "idm", "constant_velocity", "always", "never", "every_3", "every_5", "every_10", "every_20",
         "every_50", "every_100", "first_then_cache", "random_uniform", "random_matched", "oracle", "sft",
         "sft_ppo", "sft_grpo")


def _load(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"{path}: cannot read the results file: {exc}") from None


def _config(run: Path) -> dict[str, Any]:
    """The run's config with every default filled in (a config written before an option existed lacks it)."""
    return to_dict(load_config(PipelineConfig, run / "config.yaml"))


def ablation_row(spec: str, main_cfg: dict[str, Any]) -> dict[str, Any]:
    """``NAME=RUN_DIR:ROW[:RESULTS_FILE]`` -> that row renamed NAME, with its source and config differences."""
    name, sep, rest = spec.partition("=")
    parts = rest.split(":")
    if not sep or len(parts) not in (2, 3) or not name:
        raise SystemExit(f"--ablation {spec!r}: expected NAME=RUN_DIR:ROW[:RESULTS_FILE]")
    run, row = Path(parts[0]), parts[1]
    results = _load(run / (parts[2] if len(parts) == 3 else "results.json"))
    found = [r for r in results["rows"] if r["policy"] == row]
    if not found:
        raise SystemExit(f"--ablation {spec!r}: {run} has no row {row!r} (rows: "
                         f"{', '.join(r['policy'] for r in results['rows'])})")
    diff = [d for d in differences(main_cfg, _config(run)) if not d.startswith("eval.")]
    if results["meta"].get("runtime"):
        diff.append(f"eval.runtime: {results['meta']['runtime']}")
    return {**found[0], "policy": name, "ablation": {"run": str(run), "row": row, "changes": diff}}


def _f(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown(rows: list[dict[str, Any]]) -> str:
    comps = sorted({k for r in rows for k in r.get("components", {})})
    head = "| row | score | ± std | query % | interval [frames] | ms/frame | " + " | ".join(comps) + " |"
    lines = [head, "|" + "---|" * (6 + len(comps))]
    for r in rows:
        q = r.get("query_rate")
        lines.append(f"| {r['policy']} | {_f(r['score'])} | {_f(r.get('score_std'))} | "
                     f"{'-' if q is None else f'{100 * q:.1f}'} | {_f(r.get('avg_query_interval'), 1)} | "
                     f"{_f(r.get('latency_ms_per_frame'), 1)} | "
                     + " | ".join(_f(r.get("components", {}).get(c), 3) for c in comps) + " |")
    gate = next((r for r in rows if r["policy"] == "sft_grpo"), None)
    if gate and gate.get("per_type"):
        always = next((r for r in rows if r["policy"] == "always"), {})
        lines += ["", "| type | always | sft_grpo |", "|---|---:|---:|"]
        for t, s in gate["per_type"].items():
            lines.append(f"| {t} | {_f(always.get('per_type', {}).get(t))} | {_f(s)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--main", type=Path, required=True, help="the main run folder (its results.json)")
    ap.add_argument("--ablation", action="append", default=[], help="NAME=RUN_DIR:ROW[:RESULTS_FILE]")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--note", default="", help="scale, commands and wall times, kept in meta")
    ap.add_argument("--markdown", action="store_true", help="print the docs tables")
    args = ap.parse_args(argv)
    results = _load(args.main / "results.json")
    main_cfg = _config(args.main)
    order = {n: i for i, n in enumerate(ORDER)}
    rows = sorted(results["rows"], key=lambda r: order.get(r["policy"], len(order)))
    rows += [ablation_row(spec, main_cfg) for spec in args.ablation]
    meta = {**results["meta"], "main_run": str(args.main), "config": main_cfg, **({"note": args.note} if args.note else {})}
    atomic_write_json(args.out, {"benchmark": results["benchmark"], "split": results["split"], "rows": rows,
                                 "meta": meta})
    print(f"wrote {args.out}: {len(rows)} rows")
    if args.markdown:
        print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
