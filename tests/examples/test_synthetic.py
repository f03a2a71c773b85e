"""The synthetic benchmark: its exact optimum, its dynamics and its contract errors."""

from types import SimpleNamespace

import numpy as np
import pytest

from asscg.core.actions import QCD
from asscg.core.policies import make_policy
from asscg.core.protocols import Scenario
from asscg.core.runner import run_episode
from asscg.core.runtime import RuntimeConfig
from asscg.core.suite import make_suite


@pytest.fixture(scope="module")
def suite():
    s = make_suite("synthetic", {"n_train": 8, "n_val": 8, "n_test": 24, "n_frames": 60, "slow_work": 2})
    optimum = lambda: s.extra_policies["optimum"](RuntimeConfig())  # noqa: E731
    return SimpleNamespace(benchmark=s.benchmark, adapter=s.make_adapter(), optimum=optimum)


def _mod(suite):
    import sys

    return sys.modules[type(suite.benchmark).__module__]


def test_deterministic_world_optimum_is_exact(suite):
    mod = _mod(suite)
    mod.SCENARIO_TYPES["still"] = {"p_jump": 0.0, "decay_frames": 20.0, "p_glitch": 0.0, "drift": 0.001}
    try:
        scene = Scenario("still-0", "still", 7, "test")
        expected = suite.benchmark.expected_optimum("still")
        ep = run_episode(suite.benchmark, suite.adapter, suite.optimum(), scene)
        assert not ep.failed, ep.result.reason
        assert ep.score == pytest.approx(expected, abs=1e-9)
        # No jumps or glitches: the optimum refreshes on a fixed rhythm set by decay vs switch cost.
        queries = [f.frame for f in ep.frames if f.action == QCD.QUERY]
        assert len(queries) > 1 and len(set(np.diff(queries))) <= 2
    finally:
        del mod.SCENARIO_TYPES["still"]


def test_optimum_matches_its_expectation_and_beats_fixed_strides(suite):
    scenes = suite.benchmark.scenarios("test")
    opt = np.mean([run_episode(suite.benchmark, suite.adapter, suite.optimum(), s).score
                   for s in scenes])
    assert abs(opt - _mod(suite).expected_optimum(suite.benchmark, "test")) < 4.0  # 24 scenes of a stochastic world
    for name in ("always", "every_3", "every_5", "every_10", "never", "first_then_cache"):
        fixed = np.mean([run_episode(suite.benchmark, suite.adapter, make_policy(name), s).score for s in scenes])
        assert opt > fixed + 3.0, name


def test_glitch_queries_hurt_and_drop_helps(suite):
    mod = _mod(suite)
    b = suite.benchmark
    scene = next(s for s in b.scenarios("test") if s.scenario_type == "glitchy")
    pr = b.process(scene)
    assert pr.glitch.any()
    b.reset(scene, 0)
    # Guidance written during a glitch is worth nothing; fresh clean guidance is worth 1.
    w = int(np.flatnonzero(pr.glitch)[0])
    assert b.guidance_value(w, w, glitched=True, jumped=False) == 0.0
    assert b.guidance_value(w, w, glitched=False, jumped=False) == 1.0
    assert b.guidance_value(0, 30, glitched=False, jumped=False) == pytest.approx(0.5)  # decay 60 frames


def test_contract_errors(suite):
    b = suite.benchmark
    with pytest.raises(KeyError, match="unknown scenario type 'nope'"):
        b.process(Scenario("x", "nope", 1))
    with pytest.raises(KeyError, match="unknown split"):
        b.scenarios("holdout")
    b.reset(b.scenarios("test")[0], 0)
    with pytest.raises(TypeError, match="SyntheticPlan"):
        b.step("go straight")
    plan = _mod(suite).SyntheticPlan(np.zeros(4), key=12345)
    with pytest.raises(ValueError, match="never issued"):
        b.step(plan)
