"""Fault drills (``runtime.fault_rate``): a slow planner that raises or exceeds its timeout never stops a run.

Every episode completes, each failed call falls back (Cache within the reuse age, else Drop) and is counted in
its results row; the choice of failing calls is deterministic. ``bench/faults.py`` measures the score cost on
nuplan_like.
"""

import json

import pytest

from asscg.cli import run
from asscg.core.report import strip_timing
from asscg.core.runtime import InjectedFault, RuntimeConfig, SlowExecutor, fault_hits, with_fault

TINY = ["benchmark.options={n_train: 2, n_val: 2, n_test: 4, n_frames: 20, slow_work: 2}", "executor=serial",
        "eval.learned=[]", "eval.random_seeds=1"]


def _eval(out, *overrides) -> dict:
    assert run(["eval", "--benchmark", "synthetic", "--out", str(out), "--policy", "always,every_5", *TINY,
                *overrides]) == 0
    return {r["policy"]: r for r in json.loads((out / "results.json").read_text())["rows"]}


def test_fault_choice_is_deterministic_and_near_its_rate():
    cfg = RuntimeConfig(fault_rate=0.1, fault_seed=3)
    hits = [fault_hits(cfg, "scene/always/0", t) for t in range(4000)]
    assert hits == [fault_hits(cfg, "scene/always/0", t) for t in range(4000)]
    assert 0.08 < sum(hits) / len(hits) < 0.12
    assert not any(fault_hits(RuntimeConfig(), "scene/always/0", t) for t in range(100))
    res = SlowExecutor(RuntimeConfig(fault_rate=1.0)).call_now(lambda: None, 0)
    assert res.guidance is None and res.error.startswith("InjectedFault")
    with pytest.raises(InjectedFault):
        with_fault(RuntimeConfig(fault_rate=1.0), lambda: None, "k", 0)()


@pytest.mark.parametrize("bad, field", [("runtime.fault_rate=1.5", "fault_rate"),
                                        ("runtime.fault_kind=explode", "fault_kind")])
def test_bad_fault_options_are_named(tmp_path, capsys, bad, field):
    assert run(["eval", "--benchmark", "synthetic", "--out", str(tmp_path), *TINY, bad]) == 2
    assert f"runtime.{field}" in capsys.readouterr().err


def test_raising_slow_planner_falls_back_and_is_counted(tmp_path):
    clean = _eval(tmp_path / "clean")
    assert clean["always"]["slow_fallbacks"] == 0
    counts = {}
    for rate in (0.1, 0.5):
        rows = _eval(tmp_path / f"r{rate}", f"runtime.fault_rate={rate}")
        row = rows["always"]
        assert row["n_failed"] == 0 and row["n_scenes"] == 4  # every episode completes
        n_queries = 4 * 20  # always: a query each frame of 4 scenes x 20 frames
        assert row["slow_fallbacks"] == row["slow_fallback_reasons"]["InjectedFault"]
        assert 0 < row["slow_fallbacks"] < n_queries
        counts[rate] = row["slow_fallbacks"]
        assert row["query_rate"] == 1.0  # a failed call was still issued (and paid for); its frame fell back
    assert counts[0.1] < counts[0.5]
    again = _eval(tmp_path / "again", "runtime.fault_rate=0.5")  # the same calls fail in a second run
    assert {k: strip_timing(v) for k, v in again.items()} == {k: strip_timing(v) for k, v in rows.items()}


def test_slow_planner_past_its_timeout_falls_back(tmp_path):
    rows = _eval(tmp_path / "t", "runtime.fault_rate=1.0", "runtime.fault_kind=delay",
                 "runtime.fault_delay_s=0.2", "runtime.timeout_s=0.01")
    row = rows["every_5"]
    assert row["n_failed"] == 0
    # no guidance ever lands, so the buffer stays empty and the first-frame rule turns every Cache into a Query:
    # all 4 x 20 frames issue a call, each abandoned at the timeout, each frame Drops
    assert row["slow_fallback_reasons"] == {"timeout": 80} and row["slow_fallbacks"] == 80
    assert row["score"] == rows["always"]["score"]


def test_default_fault_settings_stay_out_of_stage_records():
    """Folders made before the fault options existed stay reusable; a drill's settings are kept apart."""
    import dataclasses

    from asscg.core.pipeline import PipelineConfig, stage_config

    cfg = PipelineConfig()
    assert not any(k.startswith("fault_") for k in stage_config(cfg)["runtime"])
    drill = dataclasses.replace(cfg, runtime=RuntimeConfig(fault_rate=0.1))
    assert stage_config(drill)["runtime"]["fault_rate"] == 0.1
