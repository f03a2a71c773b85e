"""A run folder records the sha256 of the weights the suite's adapter loads, so replaced weights are refused."""

import pytest
import torch

from asscg.adapters.nuplan_like.fastslow.adapter import DEFAULT_WEIGHTS, save_fast_planner
from asscg.adapters.nuplan_like.fastslow.fast_model import FastPlanner, FastPlannerConfig
from asscg.adapters.nuplan_like.suite import adapter_assets
from asscg.core.checkpoint import read_checkpoint_meta
from asscg.core.pipeline import BenchmarkSpec, PipelineConfig, Run
from asscg.core.stages import SCHEDULE_KEYS, StageMismatch


def _weights(stem, seed):
    torch.manual_seed(seed)
    save_fast_planner(stem, FastPlanner(FastPlannerConfig()))
    return read_checkpoint_meta(stem)["safetensors_sha256"]


def _run(out, weights, adapter=None):
    spec = BenchmarkSpec(name="nuplan_like", adapter=adapter, adapter_options={"weights": str(weights)})
    return Run(PipelineConfig(benchmark=spec, executor="serial"), out)


def test_assets_name_the_committed_or_given_weights(tmp_path):
    committed = read_checkpoint_meta(DEFAULT_WEIGHTS)["safetensors_sha256"]
    versions = {"generator_version": "nl-3", "metric_version": "nm-2"}
    assert adapter_assets({}) == {**versions, "fast_planner_sha256": committed}
    sha = _weights(tmp_path / "w", 0)
    assert adapter_assets({"weights": str(tmp_path / "w")}) == {**versions, "fast_planner_sha256": sha}
    assert adapter_assets({"weights": None}) == versions  # an untrained planner loads no file


def test_a_run_folder_refuses_replaced_weights(tmp_path):
    sha = _weights(tmp_path / "w", 0)
    run = _run(tmp_path / "run", tmp_path / "w")
    assert run.assets["fast_planner_sha256"] == sha
    run.stages.claim("schedules", SCHEDULE_KEYS, [])
    run.close()
    again = _run(tmp_path / "run", tmp_path / "w")  # the same weights: the stage is reused
    again.stages.claim("schedules", SCHEDULE_KEYS, [])
    again.close()
    _weights(tmp_path / "w", 1)  # retrained under the same name
    replaced = _run(tmp_path / "run", tmp_path / "w")
    with pytest.raises(StageMismatch, match="benchmark.assets.fast_planner_sha256"):
        replaced.stages.claim("schedules", SCHEDULE_KEYS, [])
    replaced.close()
