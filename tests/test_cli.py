"""The command line end to end on a tiny synthetic run: pipeline, resume, bad input, executors."""

import json

import pytest

from asscg.cli import run
from asscg.core.report import strip_timing

TINY = [
    "benchmark.options={n_train: 4, n_val: 2, n_test: 4, n_frames: 20, slow_work: 2}",
    "gate.d_model=16", "gate.n_layers=1", "gate.pool_hidden=16", "gate.dt_max=20",
    "sft.epochs=2", "sft.batch_size=4", "rl.epochs=1", "rl.batch_episodes=4",
    "collect.rollouts=2", "collect.strides=[1,5]", "train.rounds=1", "train.seeds=[0]", "eval.random_seeds=1",
]


def cli(*args) -> int:
    return run(list(args))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert cli("demo", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY) == 0
    return out


def test_demo_writes_every_row(tiny_run):
    res = json.loads((tiny_run / "results.json").read_text())
    names = {r["policy"] for r in res["rows"]}
    expected = {"always", "never", "every_1", "every_5", "first_then_cache", "random_uniform", "random_matched",
                "difficulty", "uncertainty", "optimum", "sft", "sft_ppo", "sft_grpo"}
    assert expected <= names, expected - names
    row = next(r for r in res["rows"] if r["policy"] == "always")
    for key in ("score", "components", "query_rate", "avg_query_interval", "action_ratio", "latency_ms_per_frame",
                "per_type", "n_scenes"):
        assert key in row
    assert row["query_rate"] == 1.0 and row["n_scenes"] == 4
    assert next(r for r in res["rows"] if r["policy"] == "optimum")["privileged"]
    every_1 = next(r for r in res["rows"] if r["policy"] == "every_1")  # the same schedule, evaluated once
    assert {**every_1, "policy": "always"} == row
    assert (tiny_run / "config.yaml").exists() and (tiny_run / "score_vs_compute.png").exists()


def test_demo_table_and_compare_picture(tiny_run, tmp_path):
    res = json.loads((tiny_run / "results.json").read_text())
    note = res["meta"]["note"]  # the quick preset says what its full preset reaches, with the command
    assert "configs/synthetic/full.yaml" in note
    md = (tiny_run / "results.md").read_text()
    assert md.rstrip().endswith(note) and "(privileged)" in md and md.count("| best") == 1
    for r in res["rows"]:
        assert ("collapsed" in r) == bool(r.get("learned"))
    out = tmp_path / "cmp"
    assert cli("compare", str(tiny_run / "results.json"), "--out", str(out), "--rows", "always,every_5,never,sft_grpo") == 0
    assert (out / "score_vs_compute.png").stat().st_size > 10_000
    assert {r["policy"] for r in json.loads((out / "compare.json").read_text())["rows"]} == {
        "always", "every_5", "never", "sft_grpo"}


def test_rerun_resumes_without_recomputing(tiny_run):
    ckpt = tiny_run / "models" / "sft_grpo_seed0.safetensors"
    mtime = ckpt.stat().st_mtime_ns
    assert cli("train-rl", "--benchmark", "synthetic", "--out", str(tiny_run), "executor=serial", *TINY) == 0
    assert ckpt.stat().st_mtime_ns == mtime


def test_rerun_evaluation_reads_finished_episodes(tiny_run, tmp_path, monkeypatch):
    """A second evaluation of the same folder runs no episode and gives the same rows (timings included); a
    retrained gate's row and a new row run again, the rest still come from the cache."""
    import shutil

    import torch

    from asscg.core import pipeline
    from asscg.core.tasks import load_gate, save_gate

    out = tmp_path / "run"
    shutil.copytree(tiny_run, out)
    first = json.loads((out / "results.json").read_text())
    assert len(list((out / "eval_episodes").glob("part-*.parquet"))) > 0
    ran: list[str] = []
    real = pipeline.run_task
    monkeypatch.setattr(pipeline, "run_task", lambda task: ran.append(task.policy.name) or real(task))
    args = ("eval", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY)
    assert cli(*args) == 0
    assert ran == [] and json.loads((out / "results.json").read_text())["rows"] == first["rows"]
    model, meta = load_gate(out / "models" / "sft_seed0")
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.01)
    save_gate(out / "models" / "sft_seed0", model, meta["action_space"])
    assert cli(*args, "--policy", "always,every_7", "--learned", "sft", "--planner", "") == 0
    assert sorted(set(ran)) == ["every_7", "sft"] and len(ran) == 2 * 4  # 4 test scenes each


def test_bad_config_inputs_fail_clearly(tmp_path, capsys):
    out = str(tmp_path / "o")
    assert cli("eval", "--benchmark", "synthetic", "--out", out, "gate.widht=3") == 2
    assert "unknown config key 'gate.widht'" in capsys.readouterr().err
    assert cli("eval", "--benchmark", "synthetic", "--out", out, "sft.epochs=many") == 2
    assert "'sft.epochs' expects int" in capsys.readouterr().err
    assert cli("eval", "--benchmark", "synthetic", "--out", out, "rl.lambda_call=-0.5") == 2
    assert "lambda_call" in capsys.readouterr().err
    assert cli("eval", "--benchmark", "no_such_bench", "--out", out) == 2
    assert "unknown benchmark 'no_such_bench'; known:" in capsys.readouterr().err


def test_truncated_shard_is_named_and_nothing_is_lost(tmp_path, capsys):
    out = tmp_path / "r"
    assert cli("collect", "--benchmark", "synthetic", "--out", str(out), "executor=serial", "collect.chunk=4", *TINY) == 0
    log_dir = out / "logs" / "schedules"
    shards = sorted(log_dir.glob("*.parquet"))
    manifest = (log_dir / "manifest.json").read_text()
    sizes = {p.name: p.stat().st_size for p in shards}
    victim = shards[0]
    victim.write_bytes(victim.read_bytes()[: sizes[victim.name] // 2])
    assert cli("train-sft", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY) != 0
    assert victim.name in capsys.readouterr().err
    assert (log_dir / "manifest.json").read_text() == manifest  # nothing rewritten
    assert all(p.stat().st_size == sizes[p.name] for p in shards[1:])
    assert not (out / "models").exists()


def test_checkpoint_for_another_action_space_is_refused(tiny_run, tmp_path, capsys):
    from asscg.core.tasks import load_gate, save_gate

    model, meta = load_gate(tiny_run / "models" / "sft_seed0")
    fake = tmp_path / "fake"
    save_gate(fake / "models" / "sft_seed0", model, "binary")
    assert cli("eval", "--benchmark", "synthetic", "--out", str(tmp_path / "e"), "--models", str(fake),
               "--policy", "", "--learned", "sft", "executor=serial", *TINY) == 2
    err = capsys.readouterr().err
    assert "action_space" in err and "binary" in err


def test_local_and_ray_give_identical_rows(tiny_run, tmp_path):
    pytest.importorskip("ray")
    rows = {}
    for executor in ("local", "ray"):
        out = tmp_path / executor
        assert cli("eval", "--benchmark", "synthetic", "--out", str(out), "--models", str(tiny_run),
                   "--policy", "every_5,random_uniform,uncertainty", "--learned", "sft_grpo",
                   f"executor={executor}", "workers=2", *TINY) == 0
        rows[executor] = [strip_timing(r) for r in json.loads((out / "results.json").read_text())["rows"]]
    assert rows["local"] == rows["ray"]


PLUGIN = '''
"""A third-party adapter kept outside the package: the synthetic planner with a lazier slow branch."""


class LazySlow:
    def __init__(self, benchmark, **options):
        import sys

        mod = sys.modules[type(benchmark).__module__]
        self.inner = mod.SyntheticAdapter(benchmark)
        self.name, self.token_dim, self.guidance_dim, self.cue_dim = "lazy", 8, 8, 0
        self.calls = 0

    def reset(self, scenario):
        self.inner.reset(scenario)

    def encode(self, obs):
        return self.inner.encode(obs)

    def cues(self, obs, tokens, guidance):
        return self.inner.cues(obs, tokens, guidance)

    def query_slow(self, obs, tokens):
        return self.inner.query_slow(obs, tokens)

    def plan_fast(self, obs, tokens, guidance):
        return self.inner.plan_fast(obs, tokens, guidance)
'''


def test_out_of_tree_adapter_by_path(tmp_path):
    plugin = tmp_path / "my_adapter.py"
    plugin.write_text(PLUGIN)
    out = tmp_path / "e"
    assert cli("eval", "--benchmark", "synthetic", "--out", str(out), "--policy", "every_5", "--learned", "",
               "executor=serial", f"benchmark.adapter={plugin}:LazySlow", *TINY) == 0
    row = json.loads((out / "results.json").read_text())["rows"][0]
    assert row["policy"] == "every_5" and row["query_rate"] == pytest.approx(0.2)


def test_reused_folder_refuses_another_configuration(tiny_run, capsys):
    """A finished run folder is never silently reused for other settings (stage records, asscg.core.stages)."""
    ckpt = tiny_run / "models" / "sft_grpo_seed0.safetensors"
    mtime = ckpt.stat().st_mtime_ns
    code = cli("train-rl", "--benchmark", "synthetic", "--out", str(tiny_run), "executor=serial", *TINY,
               "rl.lambda_call=0.5")
    err = capsys.readouterr().err
    assert code == 2 and "'sft_grpo_seed0' cannot be reused" in err and "rl.lambda_call: 0.0015 -> 0.5" in err
    assert "--force" in err and err.count("\n") == 1 and ckpt.stat().st_mtime_ns == mtime
    code = cli("eval", "--benchmark", "synthetic", "--out", str(tiny_run / "e"), "--models", str(tiny_run),
               "--policy", "", "--learned", "sft_grpo", "executor=serial", *TINY, "rl.lambda_call=0.5")
    assert code == 2 and "rl.lambda_call: 0.0015 -> 0.5" in capsys.readouterr().err
    # a refused evaluation leaves the folder's record of its config as it was
    recorded = (tiny_run / "config.yaml").read_text()
    code = cli("eval", "--out", str(tiny_run), "--policy", "", "--learned", "sft_grpo", "executor=serial", *TINY,
               "rl.lambda_call=0.7")
    assert code == 2 and (tiny_run / "config.yaml").read_text() == recorded


def test_seeds_travel_from_stage_to_stage(tmp_path):
    out = tmp_path / "r"
    assert cli("train-sft", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY,
               "train.seeds=[0,1]") == 0
    # later stages on the same folder start from its recorded config: both seeds, no override needed
    assert cli("eval", "--out", str(out), "--policy", "never", "--learned", "sft") == 0
    row = next(r for r in json.loads((out / "results.json").read_text())["rows"] if r["policy"] == "sft")
    assert row["seeds"] == [0, 1]


def test_force_recomputes_a_changed_stage(tmp_path):
    out = tmp_path / "r"
    assert cli("collect", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY) == 0
    assert cli("collect", "--out", str(out), "collect.strides=[1,3]") == 2
    assert cli("collect", "--out", str(out), "collect.strides=[1,3]", "--force") == 0
    from asscg.core.data import read_episodes

    policies = {e.policy for e in read_episodes(out / "logs" / "schedules")}
    assert policies == {"every_1", "every_3", "never"}


def test_cli_runs_from_any_directory_with_worker_processes(tmp_path):
    """From a folder that holds an unrelated ``asscg/`` directory (e.g. the parent of a clone), the installed
    command finds its plug-ins and its worker processes import the package, not that directory."""
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "asscg").mkdir()
    exe = Path(sys.executable).parent / "asscg"
    proc = subprocess.run([str(exe), "eval", "--benchmark", "synthetic", "--policy", "every_5", "--learned", "",
                           "--out", "out", "benchmark.options.n_test=2", "benchmark.options.n_frames=20",
                           "executor=local", "workers=1"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads((tmp_path / "out" / "results.json").read_text())["rows"]
    assert [r["policy"] for r in rows] == ["every_5"] and rows[0]["query_rate"] == pytest.approx(0.2)


def test_rl_updates_of_several_seeds_in_workers_match_one_by_one_in_process(tmp_path):
    # train-rl runs the round's updates of every (algo, seed) as jobs of one executor call; with the serial
    # executor they run one by one in this process: the checkpoints must be the same bytes
    args = [*TINY, "train.seeds=[0,1]", "train.algos=[grpo,ppo]", "train.rounds=2"]
    for name in ("local", "serial"):
        assert cli("train-rl", "--benchmark", "synthetic", "--out", str(tmp_path / name), f"executor={name}",
                   *args) == 0
    made = sorted(p.name for p in (tmp_path / "local" / "models").glob("sft_*_seed*.safetensors"))
    assert len(made) == 2 * 2 * 3  # 2 algos x 2 seeds x (2 rounds + final)
    for name in made:
        local, serial = (tmp_path / d / "models" / name for d in ("local", "serial"))
        assert local.read_bytes() == serial.read_bytes(), name
    # round 0 rolls out each seed's SFT gate: collected once per seed and shared by both algorithms
    logs = sorted(p.name for p in (tmp_path / "local" / "logs").iterdir() if p.name != "schedules")
    assert logs == ["sft_grpo_seed0_round1", "sft_grpo_seed1_round1", "sft_ppo_seed0_round1", "sft_ppo_seed1_round1",
                    "sft_seed0_round0", "sft_seed1_round0"]


def test_shared_first_round_rollouts_survive_an_rl_change(tmp_path):
    """The shared round-0 behaviour log depends on the SFT gate and the behaviour policy, not on the RL settings:
    retraining with another lambda_call under --force reuses it and replaces only the RL gates."""
    from asscg.core.data import completed_episode_ids

    out = tmp_path / "r"
    assert cli("train-rl", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY,
               "train.algos=[grpo,ppo]") == 0
    shared = out / "logs" / "sft_seed0_round0"
    before = {p.name: p.stat().st_mtime_ns for p in shared.iterdir()}
    assert len(completed_episode_ids(shared)) == 4 * 2  # 4 train scenes x 2 rollouts, once for both algorithms
    grpo = (out / "models" / "sft_grpo_seed0.safetensors").read_bytes()
    assert cli("train-rl", "--out", str(out), "rl.lambda_call=0.5", "--force") == 0
    assert {p.name: p.stat().st_mtime_ns for p in shared.iterdir()} == before
    assert (out / "models" / "sft_grpo_seed0.safetensors").read_bytes() != grpo


def test_rl_only_rows_train_from_an_untrained_gate_and_do_not_depend_on_sft(tmp_path):
    """train.rl_only trains GRPO from an untrained gate of the seed (row "grpo", the paper's NAVSIM gate): round 0
    rolls out that gate, the row is evaluated beside the SFT rows, and an SFT-only change under --force leaves
    the RL-only gate and its rollouts alone (its stages do not build on SFT)."""
    from asscg.core.checkpoint import read_checkpoint_meta

    out = tmp_path / "r"
    assert cli("demo", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY,
               "train.algos=[grpo]", "train.rl_only=[grpo]", "eval.learned=[sft,sft_grpo,grpo]",
               "eval.policies=[never]") == 0
    models = out / "models"
    assert (models / "init_seed0.safetensors").exists() and (models / "grpo_seed0.safetensors").exists()
    assert read_checkpoint_meta(models / "grpo_seed0")["row"] == "grpo"
    assert (out / "logs" / "init_seed0_round0").is_dir() and (out / "logs" / "sft_seed0_round0").is_dir()
    rows = {r["policy"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert {"sft", "sft_grpo", "grpo", "never"} <= set(rows) and rows["grpo"]["learned"]
    rl_only = (models / "grpo_seed0.safetensors").read_bytes()
    sft_grpo = (models / "sft_grpo_seed0.safetensors").read_bytes()
    assert rl_only != sft_grpo
    assert cli("train-rl", "--out", str(out), "sft.epochs=3", "--force") == 0
    assert (models / "grpo_seed0.safetensors").read_bytes() == rl_only  # untouched by an SFT change
    assert (models / "sft_grpo_seed0.safetensors").read_bytes() != sft_grpo  # retrained on the new SFT gate
    with pytest.raises(Exception, match="train.rl_only: unknown algorithm 'dqn'"):
        from asscg.core.pipeline import TrainConfig

        TrainConfig(rl_only=("dqn",))


def test_eval_runtime_probe_runs_trained_gates_under_delayed_queries(tmp_path):
    """eval.runtime evaluates the gates trained under ``runtime`` with every Query landing later (the paper's
    delayed-query probe): the gates are accepted, the rows change, the results say which runtime made them."""
    tiny_run, out = tmp_path / "run", tmp_path / "delayed"
    assert cli("demo", "--benchmark", "synthetic", "--out", str(tiny_run), "executor=serial", *TINY,
               "train.algos=[grpo]") == 0
    assert cli("eval", "--config", str(tiny_run / "config.yaml"), "--out", str(out), "--models", str(tiny_run),
               "--policy", "always", "--learned", "sft_grpo", "executor=serial",
               "eval.runtime={mode: delayed, delay_frames: 3}") == 0
    probe = json.loads((out / "results.json").read_text())
    base = {r["policy"]: r for r in json.loads((tiny_run / "results.json").read_text())["rows"]}
    rows = {r["policy"]: r for r in probe["rows"]}
    assert probe["meta"]["runtime"] == {"mode": "delayed", "delay_frames": 3}
    assert set(rows) == {"always", "sft_grpo"}
    assert rows["always"]["score"] != pytest.approx(base["always"]["score"])
    # every call lands 3 frames after its query (0 when synchronous); the slow planner's own time is reported
    assert rows["always"]["guidance_lag_frames"] == 3 and base["always"]["guidance_lag_frames"] == 0
    assert rows["always"]["slow_compute_ms_per_call"] > 0
    assert "runtime" not in json.loads((tiny_run / "results.json").read_text())["meta"]


def test_train_rl_refuses_an_sft_gate_of_another_sft_configuration(tmp_path, capsys):
    """train-rl trains on the folder's SFT gates only if they were made with this config's sft section: else it
    refuses (naming the key), and under --force retrains them before the behaviour rollouts."""
    out = tmp_path / "r"
    assert cli("train-rl", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *TINY,
               "train.algos=[grpo]") == 0
    sft = (out / "models" / "sft_seed0.safetensors").read_bytes()
    capsys.readouterr()
    assert cli("train-rl", "--out", str(out), "sft.label_smoothing=0.2") == 2
    assert "'sft_seed0' cannot be reused" in capsys.readouterr().err
    assert cli("train-rl", "--out", str(out), "sft.label_smoothing=0.2", "--force") == 0
    assert (out / "models" / "sft_seed0.safetensors").read_bytes() != sft


def test_eval_models_without_config_uses_the_gates_own_training_config(tiny_run, tmp_path):
    """``eval --models RUN`` with no --config evaluates RUN's gates under the config they were trained with (its
    eval section left out, so the command's own split and rows apply) instead of refusing them for the preset's."""
    out = tmp_path / "e"
    assert cli("eval", "--benchmark", "synthetic", "--out", str(out), "--models", str(tiny_run), "--policy", "always",
               "--learned", "sft", "--split", "val", "executor=serial") == 0
    res = json.loads((out / "results.json").read_text())
    assert res["split"] == "val" and [r["policy"] for r in res["rows"]] == ["always", "sft"]
