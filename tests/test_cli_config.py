"""Every command takes ``--config`` and ``key=value`` overrides: the suite tools (``asscg nuplan-like grid |
intervals | render``) and ``compare`` read them, and an unknown key fails naming it; bad row names fail in one
line naming the value and the fix."""

import json

import pytest

from asscg.cli import run


def _capture(monkeypatch, module: str, name: str, result=None):
    calls = []

    def fake(*args, **kwargs):
        calls.append((args, kwargs))
        return result

    monkeypatch.setattr(f"{module}.{name}", fake)
    return calls


def test_grid_reads_config_and_overrides(monkeypatch, tmp_path):
    calls = _capture(monkeypatch, "asscg.adapters.nuplan_like.tools.grid", "run_grid", {})
    monkeypatch.setattr("asscg.adapters.nuplan_like.tools.grid.print_summary", lambda s: None)
    assert run(["nuplan-like", "grid", "--out", str(tmp_path), "--split", "hard20", "--max-per-type", "1",
                "benchmark.adapter_options.weights=some/stem", "runtime.timeout_s=0.5", "executor=serial",
                "benchmark.options.max_attempts=3"]) == 0
    (scenes, out), kw = calls[0]
    assert len(scenes) == 14 and kw["adapter_options"] == {"weights": "some/stem"}
    assert kw["runtime"] == {"timeout_s": 0.5} and kw["executor"] == "serial" and kw["workers"] == 1
    assert kw["suite_options"] == {"max_attempts": 3}


def test_intervals_reads_config_and_overrides(monkeypatch, tmp_path):
    calls = _capture(monkeypatch, "asscg.adapters.nuplan_like.tools.intervals", "analyse_scenes", [])
    monkeypatch.setattr("asscg.adapters.nuplan_like.tools.intervals.save",
                        lambda r, o, t: {"scenes_with_failure": 0, "n_scenes": 0, "fraction_with_failure": 0.0})
    assert run(["nuplan-like", "intervals", "--scene", "changing_lane/3", "--out", str(tmp_path),
                "runtime.max_reuse_age=12", "workers=2", "benchmark.adapter=untrained"]) == 0
    (scenes, out, cfg), kw = calls[0]
    assert cfg.max_reuse_age == 12 and kw["workers"] == 2
    assert kw["suite"] == {"options": {}, "adapter": "untrained", "adapter_options": {}}


def test_render_reads_benchmark_options(monkeypatch, tmp_path):
    calls = _capture(monkeypatch, "asscg.adapters.nuplan_like.tools.render", "render_episode", "x.gif")
    assert run(["nuplan-like", "render", "--scene", "changing_lane/3", "--out", str(tmp_path / "x.gif"),
                "benchmark.options.simulation_frequency=20"]) == 0
    assert calls[0][1]["options"].simulation_frequency == 20


@pytest.mark.parametrize("tool, args", [("grid", []), ("intervals", ["--scene", "changing_lane/3"]),
                                        ("render", ["--scene", "changing_lane/3"])])
@pytest.mark.parametrize("bad, name", [("gate.widht=3", "gate.widht"),
                                       ("benchmark.options.nosuch=1", "benchmark.options.nosuch")])
def test_tool_unknown_key_is_named(tmp_path, capsys, tool, args, bad, name):
    assert run(["nuplan-like", tool, "--out", str(tmp_path / "o"), *args, bad]) == 2
    err = capsys.readouterr().err
    assert f"unknown config key {name!r}" in err and "Traceback" not in err


def _results(path, bench="synthetic", rows=("always", "never")):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"benchmark": bench, "split": "test", "rows": [
        {"policy": r, "score": 50.0 + i, "query_rate": 0.5, "action_ratio": {}, "components": {},
         "latency_ms_per_frame": 1.0, "per_type": {}, "n_scenes": 1,
         "avg_query_interval": 2.0, "score_std": 0.0, "seeds": [0], "gate_ms_per_frame": 0.1, "slow_ms_per_call": 1.0,
         "slow_calls_per_scene": 1.0, "n_failed": 0, "failures": [], "privileged": False, "learned": False}
        for i, r in enumerate(rows)]}))
    return str(path)


def test_compare_reads_config_and_overrides(tmp_path):
    a, b = _results(tmp_path / "a" / "results.json"), _results(tmp_path / "b" / "results.json")
    conf = tmp_path / "cmp.yaml"
    conf.write_text("rows: [always]\nplot: false\n")
    assert run(["compare", a, b, "--out", str(tmp_path / "c"), "--config", str(conf)]) == 0
    merged = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert [r["policy"] for r in merged["rows"]] == ["a:always", "b:always"]
    assert not (tmp_path / "c" / "score_vs_compute.png").exists()
    assert run(["compare", a, "--out", str(tmp_path / "d"), "rows=[never]", "plot=false"]) == 0
    assert [r["policy"] for r in json.loads((tmp_path / "d" / "compare.json").read_text())["rows"]] == ["never"]


def test_compare_unknown_key_and_bad_input_are_named(tmp_path, capsys):
    a = _results(tmp_path / "a" / "results.json")
    assert run(["compare", a, "--out", str(tmp_path / "c"), "rowz=[always]"]) == 2
    assert "unknown config key 'rowz'" in capsys.readouterr().err
    other = _results(tmp_path / "n" / "results.json", bench="nuplan_like")
    assert run(["compare", a, other, "--out", str(tmp_path / "c")]) == 2
    assert "differs from synthetic/test" in capsys.readouterr().err


@pytest.mark.parametrize("value, fix", [("nosuchpolicy", "known: every_K (e.g. every_5), always"),
                                        ("every_k", "every_K, e.g. every_5")])
def test_bad_policy_row_is_one_line_naming_value_and_fix(tmp_path, capsys, value, fix):
    assert run(["eval", "--benchmark", "synthetic", "--out", str(tmp_path), "--policy", value, "--learned", "",
                "executor=serial"]) == 2
    err = capsys.readouterr().err
    assert f"{value!r}" in err and fix in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_scalar_seed_list_is_one_line(tmp_path, capsys):
    assert run(["eval", "--benchmark", "synthetic", "--out", str(tmp_path), "train.seeds=abc"]) == 2
    err = capsys.readouterr().err
    assert "'train.seeds' expects a list, e.g. train.seeds=[0,1,2], got 'abc'" in err
    assert len(err.strip().splitlines()) == 1
