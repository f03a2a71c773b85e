"""The navsim_like presets: strict pipeline configs whose splits never share a rollout seed, with the gate's split
following ``val_t0_frames``."""

import pytest

from asscg.adapters.navsim_like.suite import split_specs
from asscg.core.config import load_config
from asscg.core.pipeline import PipelineConfig
from asscg.core.suite import suite_factory


def options(name: str):
    cfg = load_config(PipelineConfig, f"configs/navsim_like/{name}.yaml")
    return suite_factory("navsim_like").load_options(cfg.benchmark.options)


@pytest.mark.parametrize("name", ["quick", "full"])
def test_splits_use_disjoint_rollout_seeds(name):
    seeds = {s.name: set(range(s.seed0, s.seed0 + s.n_seeds)) for s in split_specs(options(name))}
    assert set(seeds) == {"navtrain", "navval", "navtest"}
    assert not seeds["navtrain"] & seeds["navval"]
    assert not seeds["navtrain"] & seeds["navtest"]
    assert not seeds["navval"] & seeds["navtest"]


def test_full_gate_split_takes_fewer_snapshots_of_more_rollouts():
    o = options("full")
    by = {s.name: s for s in split_specs(o)}
    val, test = by["navval"], by["navtest"]
    assert val.t0_frames == o.val_t0_frames == (10, 30, 50, 70, 90)
    assert val.n_seeds > test.n_seeds and len(val.t0_frames) < len(test.t0_frames)
    assert all(10 <= t <= 100 for t in val.t0_frames)  # inside the rollout's logged window


def test_quick_preset_is_todays_settings():
    cfg = load_config(PipelineConfig, "configs/navsim_like/quick.yaml")
    o = options("quick")
    assert (o.train_seeds, o.val_seeds, o.test_seeds, o.fast_epochs, o.slow_epochs, o.head) == (6, 2, 2, 30, 30, "mlp")
    assert o.slow_kind == "perceive_plan" and options("full").slow_kind == "vit"
    g = cfg.gate
    assert (g.backbone, g.d_model, g.n_layers, g.use_buffer, g.use_dt, g.cue_mlp_dim, g.cue_mlp_width) == \
        ("mlp", 64, 2, False, False, 24, 256)
    assert (cfg.sft.epochs, cfg.sft.batch_size, cfg.sft.lr) == (60, 32, 1e-3)
    r = cfg.rl
    assert (r.algo, r.gamma, r.lambda_call, r.advantage, r.epochs, r.batch_episodes, r.lr, r.beta, r.group_scale) == \
        ("grpo", 1.0, 0.003, "outcome", 8, 64, 3e-4, 0.02, "global")
    assert (cfg.collect.strides, cfg.collect.rollouts, cfg.train.rounds, cfg.train.algos) == ((1,), 8, 1, ("grpo",))
    assert cfg.eval.policies == ("never", "always", "random_matched", "oracle")
    assert cfg.eval.planners == ("pdm_closed", "constant_velocity") and cfg.eval.also_splits == ("navhard",)
