"""Fixed-schedule grid: summary logic (best schedule, ties, distinct bests) and a real resumable run."""

import json

import pytest

from asscg.core.config import ConfigError
from asscg.adapters.nuplan_like.tools.grid import SCHEDULES, run_grid, summarize
from asscg.core.data import read_table
from asscg.core.protocols import Scenario


def _rows():
    out = []
    table = {"a": {"never": 80.0, "every_1": 70.0, "first_then_cache": 75.0},
             "b": {"never": 50.0, "every_1": 60.0, "first_then_cache": 55.0},
             "c": {"never": 90.0, "every_1": 90.0, "first_then_cache": 90.0}}
    for t, scores in table.items():
        for seed in (0, 1):
            for s, v in scores.items():
                out.append({"scene_id": f"{t}/{seed}", "scenario_type": t, "schedule": s, "score": v + seed})
    return out


def test_summary_best_schedule_and_ties():
    s = summarize(_rows())
    assert s["per_type"]["a"]["best_schedule"] == "never" and s["per_type"]["a"]["best_score"] == pytest.approx(80.5)
    assert s["per_type"]["b"]["best_schedule"] == "every_1"
    # a tie goes to the cheapest schedule and is reported
    assert s["per_type"]["c"]["best_schedule"] == "never"
    assert s["per_type"]["c"]["tied"] == ["never", "first_then_cache", "every_1"]
    assert s["overall"]["never"] == pytest.approx((80.5 + 50.5 + 90.5) / 3)
    assert s["distinct_best"] == ["every_1", "never"] and s["never_best_types"] == ["a", "c"]
    assert s["n_scenes"] == 6
    assert SCHEDULES[:7] == ("every_1", "every_3", "every_5", "every_10", "every_20", "every_50", "every_100")


def test_grid_runs_and_resumes(tmp_path):
    sc = Scenario("high_lateral_acceleration/1", "high_lateral_acceleration", 1, "test")
    kw = dict(schedules=("never", "every_50"), executor="serial",
              adapter="nuplan_like.untrained")
    summary = run_grid([sc], tmp_path, **kw)
    rows = read_table(tmp_path / "grid.parquet")
    assert sorted(r["schedule"] for r in rows) == ["every_50", "never"]
    by = {r["schedule"]: r for r in rows}
    assert by["every_50"]["n_queries"] == 3 and by["never"]["n_queries"] == 0  # never: no slow call at all
    assert all(0.0 <= r["score"] <= 100.0 and "c_ego_progress_along_expert_route" in r for r in rows)
    parts = sorted((tmp_path / "parts").glob("part-*.parquet"))
    on_disk = json.loads((tmp_path / "grid_summary.json").read_text())
    assert on_disk["overall"] == summary["overall"]
    assert set(on_disk["per_type"]["high_lateral_acceleration"]["scores"]) == {"never", "every_50"}
    again = run_grid([sc], tmp_path, **kw)  # resume: nothing left to run
    assert sorted((tmp_path / "parts").glob("part-*.parquet")) == parts
    assert again == summary
    # another planner into the same folder is refused, naming what differs; nothing already there is touched
    with pytest.raises(ConfigError, match="adapter_options.*new --out"):
        run_grid([sc], tmp_path, **{**kw, "adapter_options": {"seed": 1}})
    assert sorted((tmp_path / "parts").glob("part-*.parquet")) == parts


def test_grid_refuses_a_folder_made_with_replaced_weights(tmp_path):
    """The record holds the weights' sha256: weights retrained under the same name do not resume an old folder."""
    import torch

    from asscg.adapters.nuplan_like.fastslow.adapter import save_fast_planner
    from asscg.adapters.nuplan_like.fastslow.fast_model import FastPlanner, FastPlannerConfig

    torch.manual_seed(0)
    save_fast_planner(tmp_path / "w", FastPlanner(FastPlannerConfig()))
    opts = {"adapter_options": {"weights": str(tmp_path / "w")}}
    run_grid([], tmp_path / "grid", **opts)
    record = json.loads((tmp_path / "grid" / "grid_config.json").read_text())
    assert len(record["assets"]["fast_planner_sha256"]) == 64
    run_grid([], tmp_path / "grid", **opts)  # the same weights resume
    torch.manual_seed(1)
    save_fast_planner(tmp_path / "w", FastPlanner(FastPlannerConfig()))
    with pytest.raises(ConfigError, match="assets.*new --out"):
        run_grid([], tmp_path / "grid", **opts)
