"""The qualitative figure from a run folder: both policies drawn, the gate's actions counted, bad input named."""

import pytest

from asscg.adapters.nuplan_like.tools.qualitative import qualitative_figure
from asscg.core.gate import GateConfig
from asscg.core.pipeline import BenchmarkSpec, PipelineConfig, Run, _new_gate
from asscg.core.protocols import Scenario
from asscg.core.tasks import save_gate


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = PipelineConfig(benchmark=BenchmarkSpec(name="nuplan_like", adapter="nuplan_like.untrained"),
                         gate=GateConfig(d_model=16, n_layers=1, pool_hidden=16, head_size=8), executor="serial")
    run = Run(cfg, out)
    save_gate(run.ckpt("sft_grpo", 0), _new_gate(run, 0), run.space)
    run.close()
    return out


def test_figure_draws_both_policies(run_dir, tmp_path):
    sc = Scenario("stopping_with_lead/1", "stopping_with_lead", 1, "test")
    png = tmp_path / "q.png"
    summary = qualitative_figure(run_dir, [sc], png, steps=(0, 5, 149))
    assert png.stat().st_size > 20_000
    assert set(summary) == {"stopping_with_lead/1/always", "stopping_with_lead/1/sft_grpo"}
    always = summary["stopping_with_lead/1/always"]["actions"]
    assert always == {"QUERY": 150, "CACHE": 0, "DROP": 0}
    assert sum(summary["stopping_with_lead/1/sft_grpo"]["actions"].values()) == 150


def test_bad_input_is_named(run_dir, tmp_path):
    sc = Scenario("stopping_with_lead/1", "stopping_with_lead", 1, "test")
    with pytest.raises(FileNotFoundError, match="no checkpoint of row 'sft_ppo', training seed 2"):
        qualitative_figure(run_dir, [sc], tmp_path / "q.png", row="sft_ppo", train_seed=2)
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        qualitative_figure(tmp_path, [sc], tmp_path / "q.png")
    with pytest.raises(ValueError, match=r"steps \[400\] lie beyond the last frame 150"):
        qualitative_figure(run_dir, [sc], tmp_path / "q.png", steps=(0, 400))
