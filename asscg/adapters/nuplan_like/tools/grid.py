"""The fixed-schedule grid (paper appendix A, "per-type best fixed schedule"): every scene under every schedule.

``run_grid`` rolls each scene of a split out with the default fast-slow adapter under the query strides
K in {1, 3, 5, 10, 20, 50, 100} (``every_K``), ``never`` and ``first_then_cache`` (the core's policy rows),
through the core's parallel executor, and writes

* ``DIR/parts/part-NNNNN.parquet``: finished (scene, schedule) rows, one file per executor chunk, written
  atomically; a rerun skips the pairs already there (resume);
* ``DIR/grid.parquet``: all rows -- ``scene_id, scenario_type, seed, split, schedule, score, failed, reason,
  n_queries, query_rate, frame_ms, slow_ms, fast_ms`` and one ``c_<component>`` column per metric component
  (NaN where absent);
* ``DIR/grid_config.json``: the planner and settings that made the parts (a resume with others is refused);
* ``DIR/grid_summary.json``: ``{"overall": {schedule: mean score}, "per_type": {type: {"best_schedule",
  "best_score", "scores": {schedule: mean}, "tied": [...]}}, ...}``. Ties go to the cheaper schedule (fewer
  queries), and ``tied`` lists every schedule within 1e-6 of the best.

The grid is the SFT label source: the best schedule of each scene is its per-frame label sequence.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from asscg.core.config import ConfigError
from asscg.core.data import read_table, write_table
from asscg.core.executor import make_executor
from asscg.core.io import atomic_write_json
from asscg.core.protocols import Scenario
from asscg.core.tasks import EpisodeTask, PolicySpec, SuiteRef, run_task

from ..suite import adapter_assets

STRIDES = (1, 3, 5, 10, 20, 50, 100)
SCHEDULES = tuple(f"every_{k}" for k in STRIDES) + ("never", "first_then_cache")
# cheapest first: the tie-break order (same score, less slow compute)
COST_ORDER = ("never", "first_then_cache") + tuple(f"every_{k}" for k in sorted(STRIDES, reverse=True))
COMPONENTS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
              "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
              "speed_limit_compliance", "ego_is_comfortable")


def _row(ep, scenario: Scenario, schedule: str) -> dict[str, Any]:
    frames = ep.frames
    n_q = sum(1 for f in frames if f.action == 0)
    comps = dict(ep.result.components) if ep.result is not None else {}
    row = {"scene_id": scenario.scene_id, "scenario_type": scenario.scenario_type, "seed": int(scenario.seed),
           "split": scenario.split, "schedule": schedule, "score": float(ep.score), "failed": bool(ep.failed),
           "reason": ep.result.reason if ep.result is not None else "", "n_queries": int(n_q),
           "query_rate": n_q / max(1, len(frames)),
           "frame_ms": 1e3 * float(np.mean([f.frame_s for f in frames])) if frames else math.nan,
           "slow_ms": 1e3 * float(np.mean([f.slow_s for f in frames])) if frames else math.nan,
           "fast_ms": 1e3 * float(np.mean([f.fast_s for f in frames])) if frames else math.nan}
    names = sorted(set(COMPONENTS) | {k for k in comps if isinstance(comps[k], (int, float))})
    for k in names:
        row[f"c_{k}"] = float(comps.get(k, math.nan))
    return row


def _read_parts(parts_dir: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for p in sorted(parts_dir.glob("part-*.parquet")):
        rows.extend(read_table(p))
    return rows


def summarize(rows: Sequence[dict[str, Any]], schedules: Sequence[str] = SCHEDULES) -> dict[str, Any]:
    """``{"overall", "per_type", "n_scenes", "distinct_best", "never_best_types"}`` from grid rows."""
    by: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        by.setdefault((r["scenario_type"], r["schedule"]), []).append(float(r["score"]))
    present = [s for s in schedules if any(k[1] == s for k in by)]
    overall = {s: float(np.mean([r["score"] for r in rows if r["schedule"] == s])) for s in present}
    per_type: dict[str, Any] = {}
    rank = {s: i for i, s in enumerate(COST_ORDER)}
    for t in sorted({r["scenario_type"] for r in rows}):
        scores = {s: float(np.mean(by[(t, s)])) for s in present if (t, s) in by}
        top = max(scores.values())
        tied = sorted([s for s, v in scores.items() if v >= top - 1e-6], key=lambda s: rank.get(s, 99))
        per_type[t] = {"best_schedule": tied[0], "best_score": top, "scores": scores, "tied": tied,
                       "n_scenes": len(by[(t, present[0])]) if (t, present[0]) in by else 0}
    best = [v["best_schedule"] for v in per_type.values()]
    return {"overall": overall, "per_type": per_type, "n_scenes": len({r["scene_id"] for r in rows}),
            "distinct_best": sorted(set(best)), "never_best_types": [t for t, v in per_type.items()
                                                                      if v["best_schedule"] == "never"]}


def _check_record(out: Path, record: dict[str, Any]) -> None:
    """``DIR/grid_config.json`` names what made the parts; a rerun with other settings is refused, so a reused
    folder never mixes the episodes of two planners."""
    path = out / "grid_config.json"
    if path.is_file():
        old = json.loads(path.read_text())
        differ = sorted(k for k in set(old) | set(record) if old.get(k) != record.get(k))
        if differ:
            raise ConfigError(f"{out}: its grid was run with other settings ({', '.join(differ)}: "
                              f"{ {k: old.get(k) for k in differ} } here, { {k: record.get(k) for k in differ} } "
                              f"asked); give a new --out")
    elif any(out.glob("parts/part-*.parquet")):
        raise ConfigError(f"{out}: holds grid parts without a record of their settings; give a new --out")
    else:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, record)


def run_grid(scenes: Sequence[Scenario], out: str | Path, *, schedules: Sequence[str] = SCHEDULES,
             executor: str = "local", workers: int | None = 1, chunk: int = 18, suite_options: dict | None = None,
             adapter: str | None = None, runtime: dict | None = None,
             adapter_options: dict | None = None) -> dict[str, Any]:
    """Run (or resume) the grid over ``scenes``; returns the summary (also written to ``out``).

    ``adapter`` / ``adapter_options`` pick the planner (default: the suite's fast-slow adapter with the committed
    weights; e.g. ``{"weights": STEM}`` for other weights). The settings are recorded in ``DIR/grid_config.json``
    and a resume with other settings is refused."""
    out = Path(out)
    _check_record(out, {"suite_options": dict(suite_options or {}), "adapter": adapter,
                        "adapter_options": {k: str(v) if isinstance(v, Path) else v
                                            for k, v in (adapter_options or {}).items()},
                        "runtime": dict(runtime or {}),
                        "assets": None if adapter else adapter_assets(adapter_options or {})})
    parts = out / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    done = {(r["scene_id"], r["schedule"]) for r in _read_parts(parts)}
    todo = [(sc, s) for sc in scenes for s in schedules if (sc.scene_id, s) not in done]
    n_part = len(list(parts.glob("part-*.parquet")))
    ex = make_executor(executor, workers)
    try:
        for i in range(0, len(todo), chunk):
            batch = todo[i:i + chunk]
            ref = SuiteRef("nuplan_like", dict(suite_options or {}), adapter, dict(adapter_options or {}))
            tasks = [EpisodeTask(ref, PolicySpec("fixed", s), sc, 0, 0, dict(runtime or {})) for sc, s in batch]
            eps = ex.map(run_task, tasks, desc=f"grid {i}/{len(todo)}")
            write_table(parts / f"part-{n_part:05d}.parquet", [_row(ep, sc, s) for ep, (sc, s) in zip(eps, batch)])
            n_part += 1
    finally:
        ex.close()
    wanted = {(sc.scene_id, s) for sc in scenes for s in schedules}
    rows = [r for r in _read_parts(parts) if (r["scene_id"], r["schedule"]) in wanted]
    keys = sorted({k for r in rows for k in r})
    rows = [{k: r.get(k, math.nan) for k in keys} for r in rows]
    write_table(out / "grid.parquet", rows)
    summary = summarize(rows, schedules)
    atomic_write_json(out / "grid_summary.json", summary)
    return summary


def print_summary(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    tab = Table(title=f"fixed-schedule grid ({summary['n_scenes']} scenes): overall mean score")
    for s in summary["overall"]:
        tab.add_column(s, justify="right")
    tab.add_row(*[f"{v:.2f}" for v in summary["overall"].values()])
    con.print(tab)
    tab = Table(title="per-type best fixed schedule")
    for c in ("scenario type", "best score", "best schedule", "tied", "never", "every_1"):
        tab.add_column(c)
    for t, v in summary["per_type"].items():
        tab.add_row(t, f"{v['best_score']:.2f}", v["best_schedule"], ",".join(v["tied"][1:]),
                    f"{v['scores'].get('never', math.nan):.2f}", f"{v['scores'].get('every_1', math.nan):.2f}")
    con.print(tab)
    con.print(f"distinct best schedules: {len(summary['distinct_best'])} {summary['distinct_best']}; "
              f"never best for: {summary['never_best_types'] or 'none'}")


def load_summary(out: str | Path) -> dict[str, Any]:
    return json.loads((Path(out) / "grid_summary.json").read_text())
