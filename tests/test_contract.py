"""The suite and adapter contracts, checked end to end for every registered suite and adapter (as timm tests
every registered model): a tiny instance of each suite runs real episodes through the one frame step."""

from __future__ import annotations

import numpy as np
import pytest

from asscg.core.actions import ActionSpace
from asscg.core.config import ConfigError
from asscg.core.policies import make_policy
from asscg.core.protocols import Capability, ClosedLoopAdapter, ClosedLoopBenchmark, Scenario, Suite
from asscg.core.registry import ADAPTERS, BENCHMARKS
from asscg.core.runner import run_episode
from asscg.core.stepper import EpisodeStepper, run_stepper
from asscg.core.suite import AdapterEntry, check_capabilities, make_adapter, make_suite, suite_factory

SUITES = BENCHMARKS.names()
ADAPTER_NAMES = ADAPTERS.names()


def _tiny(name: str):
    factory = suite_factory(name)
    options = dict(factory.test_options or {})
    suite = make_suite(name, options)
    return factory, options, suite


def _first_scene(suite: Suite) -> Scenario:
    scenes = list(suite.benchmark.scenarios(suite.splits.test))
    assert scenes, f"{suite.name}: test split {suite.splits.test!r} is empty"
    return scenes[0]


@pytest.mark.parametrize("name", SUITES)
def test_suite_contract(name, tmp_path):
    factory, options, suite = _tiny(name)
    assert isinstance(suite, Suite) and suite.name == name and isinstance(suite.space, ActionSpace)
    prepared = suite.prepare(tmp_path) if suite.prepare is not None else {}
    assert isinstance(prepared, dict)
    adapter, _ = make_adapter(name, options, None, prepared)
    assert isinstance(suite.benchmark, ClosedLoopBenchmark) and isinstance(adapter, ClosedLoopAdapter)
    for attr in ("token_dim", "guidance_dim", "cue_dim"):
        assert isinstance(getattr(adapter, attr), int), attr
    check_capabilities(suite, adapter)
    with pytest.raises(ConfigError, match="benchmark.options.no_such_option"):
        factory.load_options({"no_such_option": 1})
    scene = _first_scene(suite)
    space = suite.space
    always = run_episode(suite.benchmark, adapter, make_policy("always", space=space), scene, space=space)
    never = run_episode(suite.benchmark, adapter, make_policy("never", space=space), scene, space=space)
    for ep in (always, never):
        assert not ep.failed, ep.result.reason
        assert 0.0 <= ep.score <= 100.0 and len(ep.frames) == suite.benchmark.n_frames
        assert all(f.tokens is None for f in ep.frames)  # features only when asked for
    assert all(f.action == space.costly for f in always.frames)
    assert all(f.action == space.null and f.used == "drop" and f.slow_s == 0.0 for f in never.frames)
    if suite.has(Capability.FORK):
        _check_fork(suite, adapter, scene)


def _check_fork(suite: Suite, adapter, scene: Scenario) -> None:
    """A fork taken mid-episode and the original, driven by the same policy, end with the same score."""
    space = suite.space
    stepper = EpisodeStepper(suite.benchmark, adapter, scene, space=space, policy_name="every_5", forkable=True)
    policy = make_policy("every_5", space=space)
    policy.reset(stepper.start().context)
    for _ in range(min(7, suite.benchmark.n_frames - 1)):
        stepper.apply(policy.act(stepper.observe()))
    fork = stepper.fork()
    rest = run_stepper(fork, make_policy("every_5", space=space))
    while (inp := stepper.observe()) is not None:
        stepper.apply(policy.act(inp))
    base = stepper.finish()
    assert not base.failed and rest.score == pytest.approx(base.score, abs=1e-9)
    assert [f.action for f in rest.frames] == [f.action for f in base.frames]


@pytest.mark.parametrize("name", SUITES)
def test_reference_planners_run(name, tmp_path):
    _, options, suite = _tiny(name)
    scene = _first_scene(suite)
    for planner in sorted(suite.planners):
        adapter, privileged = make_adapter(name, options, f"planner:{planner}")
        ep = run_episode(suite.benchmark, adapter, make_policy("never", space=suite.space), scene, space=suite.space)
        assert not ep.failed, f"{planner}: {ep.result.reason}"
        assert isinstance(privileged, bool)


@pytest.mark.parametrize("spec", ADAPTER_NAMES)
def test_registered_adapter_contract(spec, tmp_path):
    entry = ADAPTERS.get(spec)
    assert isinstance(entry, AdapterEntry), f"{spec}: ADAPTERS entries are AdapterEntry values"
    _, options, suite = _tiny(entry.suite)
    extra = suite.prepare(tmp_path) if suite.prepare else {}
    adapter, _ = make_adapter(entry.suite, options, spec, extra)
    assert isinstance(adapter, ClosedLoopAdapter)
    scene = _first_scene(suite)
    policy = make_policy("every_5" if suite.space.uses_buffer else "always", space=suite.space)
    ep = run_episode(suite.benchmark, adapter, policy, scene, space=suite.space, keep_features=True)
    assert not ep.failed, ep.result.reason
    tokens = np.stack([f.tokens for f in ep.frames])
    assert tokens.shape[-1] == adapter.token_dim and np.isfinite(tokens).all()
    assert all(np.asarray(f.cues).shape == (adapter.cue_dim,) for f in ep.frames)
