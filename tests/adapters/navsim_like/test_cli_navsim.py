"""navsim_like from the command line: its own tools (``asscg navsim-like train-branch / render``), the generic
``asscg eval / demo -b navsim_like`` on a tiny hand-built store, and their one-line errors."""

import json

import numpy as np
import pytest
import yaml

from asscg.adapters.navsim_like.train_branch import build_branch
from asscg.cli import run
from asscg.core.actions import BINARY_SPACE
from asscg.core.checkpoint import save_checkpoint
from asscg.core.gate import GateNetwork
from asscg.core.pipeline import PipelineConfig
from asscg.core.config import load_config
from asscg.core.tasks import save_gate

from .conftest import tiny_overrides, tiny_store


def cli(*args) -> int:
    return run([str(a) for a in args])


def _error_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("error")]


def test_bad_branch_head_and_option_are_refused(capsys, tmp_path):
    x = tmp_path / "x"
    assert cli("navsim-like", "train-branch", "--branch", "medium", "--out", x) == 2
    assert _error_lines(capsys) == ["error: --branch must be fast or slow, got 'medium'"]
    assert cli("navsim-like", "train-branch", "--branch", "fast", "--head", "gru", "--out", x) == 2
    assert _error_lines(capsys) == ["error: --head must be mlp or diffusion, got 'gru'"]
    assert cli("navsim-like", "train-branch", "--branch", "fast", "--out", x, "benchmark.options.head=gru") == 2
    (line,) = _error_lines(capsys)
    assert "benchmark.options.head" in line and "'gru'" in line
    assert cli("navsim-like", "train-branch", "--branch", "fast", "--out", x, "benchmark.options.nope=1") == 2
    (line,) = _error_lines(capsys)
    assert "benchmark.options.nope" in line
    assert not x.exists()


def test_unknown_option_fails_in_one_line(capsys, tmp_path):
    assert cli("demo", "-b", "navsim_like", "--out", tmp_path / "d", "benchmark.options.nope=1") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "benchmark.options.nope" in err[0]


def test_presets_load_strictly():
    for name in ("quick", "full"):
        cfg = load_config(PipelineConfig, f"configs/navsim_like/{name}.yaml")
        assert cfg.benchmark.name == "navsim_like" and cfg.rl.lambda_call == 0.003
        assert cfg.collect.strides == (1,) and cfg.eval.learned == ("sft", "sft_grpo")


def test_train_branch_runs_on_its_own(tmp_path):
    tiny_store(tmp_path / "scenes")
    out = tmp_path / "run"
    assert cli("navsim-like", "train-branch", "--branch", "fast", "--epochs", "1", "--out", out,
               *tiny_overrides(tmp_path / "scenes")) == 0
    meta = json.loads((out / "branches" / "fast.json").read_text())
    assert meta["epochs_done"] == 1 and meta["head"] == "mlp" and np.isfinite(meta["loss"])
    assert not (out / "branches" / "slow.json").exists()
    # a finished branch of another head is refused, not silently reused
    assert cli("navsim-like", "train-branch", "--branch", "fast", "--head", "diffusion", "--out", out,
               *tiny_overrides(tmp_path / "scenes")) == 2


def test_render(tmp_path, capsys):
    tiny_store(tmp_path / "scenes")
    png = tmp_path / "cam.png"
    over = tiny_overrides(tmp_path / "scenes")
    assert cli("navsim-like", "render", "--scene", "changing_lane/32000/10", "--out", png, *over) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert cli("navsim-like", "render", "--scene", "changing_lane/1/1", "--out", png, *over) == 2
    (line,) = _error_lines(capsys)
    assert "changing_lane/1/1" in line


def _branches(folder):
    for name in ("fast", "slow"):
        m = build_branch(name)
        save_checkpoint(folder / name, m, {**m.describe(), "epochs_done": 1})


def _gate(stem, cue_dim=32):
    from asscg.core.gate import GateConfig

    cfg = load_config(PipelineConfig, "configs/navsim_like/quick.yaml").gate
    assert isinstance(cfg, GateConfig)
    save_gate(stem, GateNetwork(cfg, 64, 0, cue_dim, 2), BINARY_SPACE, {"row": stem.name})


@pytest.mark.slow  # renders and scores every row on a tiny store (about 20 s on an idle core)
def test_eval_runs_on_its_own(tmp_path, capsys):
    tiny_store(tmp_path / "scenes")
    run_dir = tmp_path / "run"
    _branches(run_dir / "branches")
    for row in ("sft", "sft_grpo"):
        _gate(run_dir / "models" / f"{row}_seed0")
    out = tmp_path / "eval"
    over = tiny_overrides(tmp_path / "scenes", branches_dir=str(run_dir / "branches"))
    assert cli("eval", "-b", "navsim_like", "--executor", "serial", "--models", run_dir, "--out", out, *over) == 0
    res = json.loads((out / "results.json").read_text())
    rows = {r["policy"]: r for r in res["rows"]}
    assert list(rows) == ["pdm_closed", "constant_velocity", "never", "always", "random_matched", "oracle", "sft",
                          "sft_grpo"]
    assert rows["always"]["query_rate"] == 1.0 and rows["never"]["query_rate"] == 0.0
    assert rows["oracle"]["privileged"] and rows["pdm_closed"]["privileged"]
    assert rows["oracle"]["score"] >= max(rows["always"]["score"], rows["never"]["score"])  # the better per scene
    assert set(rows["never"]["components"]) >= {"nc", "dac", "ep", "ttc", "comfort"}
    assert yaml.safe_load((out / "config.yaml").read_text())["benchmark"]["adapter_options"]["models_dir"] == \
        str(run_dir / "branches")
    # a gate trained with the consistency cue (33 cues) does not fit this adapter (32): refused by the core
    _gate(run_dir / "models" / "sft_seed0", cue_dim=33)
    capsys.readouterr()
    assert cli("eval", "-b", "navsim_like", "--executor", "serial", "--models", run_dir, "--out", out, *over) == 2
    assert "cue_dim: checkpoint=33, model=32" in capsys.readouterr().err


@pytest.mark.slow  # the whole pipeline on a tiny store (about 30 s on an idle core)
def test_demo_trains_with_the_lambda_call_given(tmp_path):
    tiny_store(tmp_path / "scenes")
    out = tmp_path / "d"
    assert cli("demo", "-b", "navsim_like", "--executor", "serial", "--out", out, "rl.lambda_call=0.01",
               "sft.epochs=2", "rl.epochs=1", "collect.rollouts=2", *tiny_overrides(tmp_path / "scenes")) == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["rl"]["lambda_call"] == 0.01 and cfg["collect"]["strides"] == [1]
    assert cfg["benchmark"]["adapter_options"] == {"models_dir": str(out / "branches"), "consistency": False}
    meta = json.loads((out / "models" / "sft_grpo_seed0.json").read_text())
    assert meta["rl"]["lambda_call"] == 0.01 and meta["action_space"] == "binary"
    assert (out / "results.json").is_file() and (out / "results_navhard.json").is_file()
    hard = json.loads((out / "results_navhard.json").read_text())
    assert hard["split"] == "navhard" and hard["rows"][0]["n_scenes"] == 1  # round(0.33 * 2) = 1 scene
