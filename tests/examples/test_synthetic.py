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


def _scalar_q_tables(bench, kp, max_reuse_age):
    """The backward induction one state at a time (the vectorised ``q_tables`` must reproduce it bit for bit)."""
    p, T = bench.params, bench.n_frames
    pj, pg, stay, c = kp["p_jump"], kp["p_glitch"], p.glitch_stay, p.switch_cost
    EMPTY = T
    v_age = np.clip(1.0 - np.arange(T + 1) / kp["decay_frames"], 0.0, 1.0)
    v_age[EMPTY] = 0.0
    Q = np.full((T, T + 1, 2, 2, 2, 3), -np.inf)
    V = np.zeros((T + 1, 2, 2, 2))
    for t in range(T - 1, -1, -1):
        def expect(a2, ok2, u2, g):
            pg2 = stay if g else pg
            total = 0.0
            for g2, pr in ((1, pg2), (0, 1.0 - pg2)):
                total += pr * (((1 - pj) * V[a2, 1, u2, g2] + pj * V[a2, 0, u2, g2]) if ok2 else V[a2, 0, u2, g2])
            return total

        for a in range(T + 1):
            for ok in (0, 1):
                if a == EMPTY and ok:
                    continue
                for u in (0, 1):
                    for g in (0, 1):
                        Q[t, a, ok, u, g, QCD.QUERY] = (1.0 - g) - (c if t > 0 else 0.0) + expect(1, 1 - g, 1, g)
                        if a != EMPTY and (max_reuse_age is None or a <= max_reuse_age):
                            Q[t, a, ok, u, g, QCD.CACHE] = ok * v_age[a] - (c if u == 0 and t > 0 else 0.0) + \
                                expect(min(a + 1, T - 1), ok, 1, g)
                        if a != EMPTY:
                            Q[t, a, ok, u, g, QCD.DROP] = p.drop_value - (c if u == 1 and t > 0 else 0.0) + \
                                expect(min(a + 1, T - 1), ok, 0, g)
        V = Q[t].max(axis=-1)
        V[~np.isfinite(V)] = 0.0
    return Q


def test_vectorised_q_tables_equal_the_scalar_induction(suite):
    mod = _mod(suite)
    for kind in ("volatile", "glitchy"):
        for limit in (None, 7):
            bench = suite.benchmark
            bench._q_cache.pop((kind, limit), None)
            assert np.array_equal(bench.q_tables(kind, limit), _scalar_q_tables(bench, mod.SCENARIO_TYPES[kind], limit))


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
