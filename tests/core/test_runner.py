"""The episode loop: real skipping of slow calls, fallbacks, async/delayed landing, failures, determinism."""

import time
from types import SimpleNamespace

import numpy as np
import pytest

from asscg.core.actions import QCD
from asscg.core.policies import MissingSignal, make_policy
from asscg.core.protocols import Decision, GateCues
from asscg.core.runner import run_episode
from asscg.core.runtime import RuntimeConfig
from asscg.core.suite import make_suite


@pytest.fixture(scope="module")
def suite():
    s = make_suite("synthetic", {"n_train": 4, "n_val": 4, "n_test": 4, "n_frames": 30, "slow_work": 5})
    return SimpleNamespace(benchmark=s.benchmark, adapter=s.make_adapter(), space=s.space)


class CountingAdapter:
    """Wraps the synthetic adapter; counts slow calls and can fail or stall them."""

    def __init__(self, inner, fail_at=(), sleep_s=0.0, fast_fail_at=None, fast_sleep_s=0.0):
        self.inner, self.fail_at, self.sleep_s, self.fast_fail_at = inner, set(fail_at), sleep_s, fast_fail_at
        self.fast_sleep_s = fast_sleep_s
        self.name, self.token_dim, self.guidance_dim, self.cue_dim = "counting", inner.token_dim, inner.guidance_dim, 0
        self.calls: list[int] = []

    def reset(self, scenario):
        self.calls = []
        self.inner.reset(scenario)

    def encode(self, obs):
        return self.inner.encode(obs)

    def cues(self, obs, tokens, guidance):
        return self.inner.cues(obs, tokens, guidance)

    def query_slow(self, obs, tokens):
        self.calls.append(obs.frame)
        if self.sleep_s:
            time.sleep(self.sleep_s)
        if obs.frame in self.fail_at:
            raise RuntimeError("slow planner crashed")
        return self.inner.query_slow(obs, tokens)

    def plan_fast(self, obs, tokens, guidance):
        if obs.frame == self.fast_fail_at:
            raise ValueError("trajectory has NaN")
        if self.fast_sleep_s:
            time.sleep(self.fast_sleep_s)
        return self.inner.plan_fast(obs, tokens, guidance)


class Scripted:
    name, learned, privileged = "scripted", False, False

    def __init__(self, actions):
        self.actions = actions

    def reset(self, context):
        pass

    def act(self, inp):
        return Decision(self.actions[inp.frame])


def _scene(suite):
    return suite.benchmark.scenarios("test")[0]


def test_slow_runs_only_on_query(suite):
    adapter = CountingAdapter(suite.adapter)
    ep = run_episode(suite.benchmark, adapter, make_policy("every_5"), _scene(suite))
    assert adapter.calls == list(range(0, 30, 5))
    assert [f.action for f in ep.frames[:6]] == [0, 1, 1, 1, 1, 0]
    assert all(f.slow_s == 0.0 for f in ep.frames if f.action != QCD.QUERY)
    assert all(f.slow_s > 0.0 for f in ep.frames if f.action == QCD.QUERY)
    assert [f.guidance_age for f in ep.frames[:6]] == [0, 1, 2, 3, 4, 0]
    never = run_episode(suite.benchmark, adapter, make_policy("never"), _scene(suite))
    # never makes no slow call at all (the paper's All-Drop), not even at frame 0
    assert adapter.calls == [] and never.frames[0].forced == "" and {f.used for f in never.frames} == {"drop"}


def test_frame0_forced_and_cache_never_on_empty(suite):
    adapter = CountingAdapter(suite.adapter)
    ep = run_episode(suite.benchmark, adapter, Scripted([1] * 30), _scene(suite))
    assert ep.frames[0].proposed == QCD.CACHE and ep.frames[0].action == QCD.QUERY
    assert ep.frames[0].forced == "empty_buffer"
    ep = run_episode(suite.benchmark, adapter, Scripted([1] * 30), _scene(suite), runtime=RuntimeConfig(max_reuse_age=9))
    assert [f.frame for f in ep.frames if f.action == QCD.QUERY] == [0, 10, 20]
    assert {f.forced for f in ep.frames if f.frame in (10, 20)} == {"max_reuse_age"}


def test_slow_failure_falls_back_and_loop_continues(suite):
    adapter = CountingAdapter(suite.adapter, fail_at={0, 5, 6})
    ep = run_episode(suite.benchmark, adapter, make_policy("always"), _scene(suite), runtime=RuntimeConfig(max_reuse_age=0))
    assert not ep.failed and len(ep.frames) == 30
    assert ep.frames[0].used == "drop" and "RuntimeError" in ep.frames[0].slow_error  # empty buffer -> drop
    assert ep.frames[5].used == "drop"  # age 1 > max_reuse_age 0 -> drop
    ep = run_episode(suite.benchmark, adapter, make_policy("always"), _scene(suite))
    assert ep.frames[5].used == "cache" and ep.frames[5].guidance_age == 1 and ep.frames[6].guidance_age == 2


def test_timeout_falls_back(suite):
    # the call sleeps 30x the timeout: a main thread descheduled on a loaded machine still waits past the timeout
    # before the call returns
    adapter = CountingAdapter(suite.adapter, sleep_s=0.3)
    ep = run_episode(suite.benchmark, adapter, make_policy("every_10"), _scene(suite),
                     runtime=RuntimeConfig(timeout_s=0.01))
    assert not ep.failed
    assert all("timeout" in f.slow_error for f in ep.frames if f.action == QCD.QUERY)
    assert all(f.used == "drop" for f in ep.frames)


def test_delayed_guidance_lands_after_delay(suite):
    adapter = CountingAdapter(suite.adapter)
    ep = run_episode(suite.benchmark, adapter, make_policy("every_10"), _scene(suite),
                     runtime=RuntimeConfig(mode="delayed", delay_frames=3))
    used = [f.used for f in ep.frames]
    assert used[:4] == ["drop", "drop", "drop", "cache"]  # frame-0 query lands at frame 3
    assert ep.frames[3].guidance_age == 3  # age counts from the query frame
    assert used[10:14] == ["cache"] * 4 and ep.frames[13].guidance_age == 3


def test_async_guidance_lands_when_done(suite):
    adapter = CountingAdapter(suite.adapter, sleep_s=0.02, fast_sleep_s=0.005)
    ep = run_episode(suite.benchmark, adapter, make_policy("always"), _scene(suite), runtime=RuntimeConfig(mode="async"))
    assert not ep.failed
    assert ep.frames[0].used == "drop"  # nothing has landed yet
    pending = [f for f in ep.frames if f.slow_pending]
    assert pending  # queries proposed while one is in flight are not duplicated ...
    # ... nor counted or charged: the applied action is the fallback
    assert all(f.action != QCD.QUERY and f.forced == "slow_pending" for f in pending)
    assert sum(f.action == QCD.QUERY for f in ep.frames) == len(adapter.calls)
    assert len(adapter.calls) < 30 and any(f.used == "cache" for f in ep.frames)
    # The loop does not wait for the worker: frames are much shorter than the slow call.
    assert np.median([f.frame_s for f in ep.frames]) < 0.015


def test_fast_planner_failure_is_recorded(suite):
    adapter = CountingAdapter(suite.adapter, fast_fail_at=7)
    ep = run_episode(suite.benchmark, adapter, make_policy("always"), _scene(suite))
    assert ep.failed and ep.score == 0.0 and "frame 7" in ep.result.reason and "NaN" in ep.result.reason
    assert len(ep.frames) == 8


def test_determinism_and_policy_seeding(suite):
    scene = _scene(suite)
    a = run_episode(suite.benchmark, suite.adapter, make_policy("random_uniform"), scene, seed=3)
    b = run_episode(suite.benchmark, suite.adapter, make_policy("random_uniform"), scene, seed=3)
    c = run_episode(suite.benchmark, suite.adapter, make_policy("random_uniform"), scene, seed=4)
    assert [f.action for f in a.frames] == [f.action for f in b.frames] and a.score == b.score
    assert [f.action for f in a.frames] != [f.action for f in c.frames]


def test_signal_policies_need_their_signal(suite):
    ep = run_episode(suite.benchmark, suite.adapter, make_policy("difficulty", threshold=0.0), _scene(suite))
    assert all(f.action == QCD.QUERY for f in ep.frames)
    # an adapter without the signal: the run stops with the cause named, rather than with 0-score episodes
    class NoUncertainty(SimpleNamespace):
        def cues(self, obs, tokens, guidance):
            cues = suite.adapter.cues(obs, tokens, guidance)
            return GateCues(cues.vector, {"difficulty": cues.signals["difficulty"]}, source="no_uncertainty")

    a = suite.adapter
    adapter = NoUncertainty(name="no_uncertainty", token_dim=a.token_dim, guidance_dim=a.guidance_dim,
                            cue_dim=a.cue_dim, reset=a.reset, encode=a.encode, query_slow=a.query_slow,
                            plan_fast=a.plan_fast)
    with pytest.raises(MissingSignal, match="'uncertainty'.*no_uncertainty.*offers: \\['difficulty'\\]"):
        run_episode(suite.benchmark, adapter, make_policy("uncertainty"), _scene(suite))
    with pytest.raises(ValueError, match="stride"):
        make_policy("every_0")
    with pytest.raises(ValueError, match="ratio"):
        make_policy("random_matched", ratio=[1, 2])


def test_lockstep_rollouts_equal_sequential_ones(suite):
    import copy

    import torch

    from asscg.core.gate import GateConfig, GateNetwork
    from asscg.core.policies import LearnedGate
    from asscg.core.runner import run_episodes_lockstep

    torch.manual_seed(0)
    model = GateNetwork(GateConfig(d_model=16, n_layers=1, pool_hidden=16), 8, 8, 0, 3)
    scene, seeds, rollouts = _scene(suite), [11, 12, 13], [0, 1, 2]
    seq = [run_episode(suite.benchmark, suite.adapter, LearnedGate(model, "g", sample=True), scene, seed=s, rollout=r)
           for s, r in zip(seeds, rollouts)]
    worlds = [copy.deepcopy((suite.benchmark, suite.adapter)) for _ in seeds]
    lock = run_episodes_lockstep(worlds, LearnedGate(model, "g", sample=True), scene, seeds=seeds, rollouts=rollouts)
    for a, b in zip(seq, lock):
        assert [f.action for f in a.frames] == [f.action for f in b.frames]
        assert a.score == b.score and a.episode_id == b.episode_id
        np.testing.assert_allclose([f.log_prob for f in a.frames], [f.log_prob for f in b.frames], atol=1e-5)
    assert len({tuple(f.action for f in e.frames) for e in lock}) > 1  # different seeds explore differently


def test_intent_and_compute_time_are_recorded(suite):
    from asscg.core.records import EpisodeArrays
    from asscg.core.runner import episode_arrays

    ep = run_episode(suite.benchmark, suite.adapter, make_policy("every_5"), _scene(suite), keep_features=True)
    queried = [f for f in ep.frames if f.action == QCD.QUERY]
    assert all(f.intent.startswith("regime") and f.slow_compute_s > 0 for f in queried)
    assert all(f.intent == "" and f.slow_compute_s == 0 for f in ep.frames if f.action != QCD.QUERY)
    arrays: EpisodeArrays = episode_arrays(suite.benchmark, ep)
    assert arrays.intent[0].startswith("regime") and arrays.slow_compute_s[0] > 0 and arrays.intent[1] == ""


def test_fork_needs_the_declared_capability(suite):
    from asscg.core.protocols import ContractError
    from asscg.core.stepper import EpisodeStepper

    scene = _scene(suite)
    stepper = EpisodeStepper(suite.benchmark, suite.adapter, scene, policy_name="every_5").start()
    with pytest.raises(ContractError, match="fork"):
        stepper.fork()  # the synthetic suite does not declare the fork capability


def test_random_rows_draw_per_scene_even_when_ids_share_a_long_prefix():
    """Each scene gets its own random stream: ids that differ only after their first 16 bytes (navsim_like's
    TYPE/SEED/T0, synthetic's split-NNNN) must not draw the same actions."""
    from asscg.core.actions import BINARY_SPACE
    from asscg.core.protocols import EpisodeContext, Scenario

    def first_draw(scene_id: str) -> int:
        policy = make_policy("random_matched", space=BINARY_SPACE, ratio=[1, 1])
        policy.reset(EpisodeContext(Scenario(scene_id, "t", 0), 0, 1))
        return policy.act(None).action

    for prefix in ("behind_long_vehicle/32000/", "train-00"):
        draws = [first_draw(f"{prefix}{i}") for i in range(40)]
        assert 10 < sum(draws) < 30, (prefix, draws)
    assert first_draw("changing_lane/32000/10") == first_draw("changing_lane/32000/10")  # stable
