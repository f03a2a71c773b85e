"""Interval analysis: its logic on a tiny deterministic world where a query at frames 20..29 is harmful."""

import copy

import numpy as np
import pytest

from asscg.adapters.nuplan_like.tools.intervals import (
    ForcedAction,
    IntervalConfig,
    analyse_scene,
    draw_timeline,
    format_intervals,
    save,
    statistics,
)
from asscg.core.actions import QCD
from asscg.core.policies import make_policy
from asscg.core.protocols import GateCues, Guidance, Scenario, SceneTokens, ScoreBreakdown, StepOutcome
from asscg.core.runner import run_episode


class _World:
    def __init__(self):
        self.t = 0
        self.penalty = 0


class _Bench:
    """1-D toy world: a plan < 0 costs one point per frame; score = 100 - penalty."""

    n_frames = 60

    def reset(self, scenario, seed=0):
        self.world = _World()
        return 0

    def step(self, plan):
        self.world.penalty += int(plan < 0)
        self.world.t += 1
        return StepOutcome(self.world.t, self.world.t >= self.n_frames)

    def fork(self):
        twin = _Bench()
        twin.world = copy.deepcopy(self.world)
        return twin

    def score(self, episode=None):
        return ScoreBreakdown(float(100 - self.world.penalty))


class _Adapter:
    """The slow planner is wrong (latent -1) when queried at frames 20..29; the fast plan follows the latent."""

    name, token_dim, guidance_dim, cue_dim = "toy", 1, 2, 0

    def reset(self, scenario):
        pass

    def fork(self):
        return self

    def encode(self, obs):
        return SceneTokens(np.zeros((1, 1), np.float32), np.ones(1, bool))

    def cues(self, obs, tokens, guidance):
        return GateCues()

    def query_slow(self, obs, tokens):
        bad = 20 <= obs < 30
        return Guidance(np.array([-1.0, 1.0] if bad else [1.0, 0.0], np.float32))

    def plan_fast(self, obs, tokens, guidance):
        return 0.5 if guidance is None else float(guidance.latent[0])


SC = Scenario("toy/0", "toy", 0)


def test_intervals_on_toy_world(tmp_path):
    res = analyse_scene(SC, IntervalConfig(base="every_10", every=5, tau_perf=1.0, tau_sim=0.95),
                        bench=_Bench(), adapter=_Adapter())
    assert res.query_frames == [0, 10, 20, 30, 40, 50]
    assert res.base_score == 90.0  # the query at 20 is followed for 10 frames
    assert res.effective == [(0, 10), (10, 20), (20, 30), (30, 40), (40, 50), (50, 60)]
    # re-querying inside a window gives the same latent, except at the wrong frames 20..29 after the query at 10
    assert res.equivalent[1] == (10, 20) and res.equivalent[2] == (20, 30)
    assert np.isnan(res.similarity[0]) and res.similarity[5] == pytest.approx(1.0)
    d = dict(zip(res.candidates, res.delta))
    assert d[20] == -10.0  # querying at 20 (base) vs caching the good frame-10 latent
    assert d[25] == 0.0 and d[5] == 0.0 and d[15] == 0.0
    assert res.failure_frames == [20] and res.failure == [(20, 25)]
    text = format_intervals(res)
    assert "failure intervals   : [20,25)" in text
    assert draw_timeline(res, tmp_path / "t.png").stat().st_size > 1000
    stats = save([res], tmp_path, 1.0)
    assert stats["scenes_with_failure"] == 1 and (tmp_path / "intervals.json").is_file()


def test_first_then_cache_base_and_threshold():
    cfg = IntervalConfig(base="first_then_cache", every=5, tau_perf=1.0)
    res = analyse_scene(SC, cfg, bench=_Bench(), adapter=_Adapter())
    assert res.query_frames == [0] and res.base_score == 100.0
    d = dict(zip(res.candidates, res.delta))
    assert d[20] == -40.0 and d[25] == -35.0 and d[30] == 0.0  # a wrong query is then kept to the end
    assert res.failure == [(20, 30)]
    assert not analyse_scene(SC, IntervalConfig(base="first_then_cache", tau_perf=50.0), bench=_Bench(),
                             adapter=_Adapter()).has_failure
    assert statistics([res], 1.0)["fraction_with_failure"] == 1.0
    with pytest.raises(ValueError, match="every"):
        IntervalConfig(every=0)


def test_analyse_scenes_resumes_and_refuses_a_mixed_config(tmp_path, monkeypatch):
    import asscg.adapters.nuplan_like.tools.intervals as iv

    calls = []

    def toy_one(job):  # the serial executor runs it in-process, so the toy world can stand in
        scenario, cfg, known = job
        calls.append(scenario.scene_id)
        from dataclasses import asdict
        return asdict(analyse_scene(scenario, IntervalConfig(**cfg), bench=_Bench(), adapter=_Adapter(),
                                    known=iv._from_dict(known) if known else None))

    monkeypatch.setattr(iv, "_analyse_one", toy_one)
    cfg = IntervalConfig(base="every_10", every=5)
    scenes = [Scenario("toy/0", "toy", 0), Scenario("toy/1", "toy", 1)]
    first = iv.analyse_scenes(scenes[:1], tmp_path, cfg, executor="serial")
    assert calls == ["toy/0"] and (tmp_path / "scenes" / "toy_0.json").is_file()
    both = iv.analyse_scenes(scenes, tmp_path, cfg, executor="serial")
    assert calls == ["toy/0", "toy/1"]  # toy/0 came from its file
    assert both[0].failure == first[0].failure == [(20, 25)] and both[0].effective == first[0].effective
    with pytest.raises(ValueError, match="measured with"):
        iv.analyse_scenes(scenes, tmp_path, IntervalConfig(base="every_10", every=10), executor="serial")


def _count_rollouts(monkeypatch):
    """Counts the alternative-branch rollouts (episodes driven by a ForcedAction; not the base episode)."""
    import asscg.adapters.nuplan_like.tools.intervals as iv

    n = {"finish": 0}
    orig = iv.run_stepper

    def counted(stepper, policy):
        n["finish"] += isinstance(policy, ForcedAction)
        return orig(stepper, policy)

    monkeypatch.setattr(iv, "run_stepper", counted)
    return n


def test_prune_skips_only_rollouts_that_cannot_fail(monkeypatch):
    n = _count_rollouts(monkeypatch)
    full = analyse_scene(SC, IntervalConfig(base="every_10", every=5, tau_perf=95.0), bench=_Bench(), adapter=_Adapter())
    assert n["finish"] == 11
    pruned = analyse_scene(SC, IntervalConfig(base="every_10", every=5, tau_perf=95.0, prune=True), bench=_Bench(),
                           adapter=_Adapter())
    assert n["finish"] == 11 + 5  # base 90 <= tau 95: only the base's own query frames 10..50 are rolled out
    d_full, d_pruned = dict(zip(full.candidates, full.delta)), dict(zip(pruned.candidates, pruned.delta))
    assert all(np.isnan(d_pruned[t]) for t in (5, 15, 25, 35, 45, 55))
    assert all(d_pruned[t] == d_full[t] for t in (10, 20, 30, 40, 50))
    assert pruned.failure == full.failure == []  # the verdict is the same by construction
    assert "worst delta" in format_intervals(pruned)
    assert statistics([pruned], 95.0)["fraction_candidates_query_worse"] == 0.0
    # with a base above tau_perf nothing is pruned
    assert not np.isnan(analyse_scene(SC, IntervalConfig(every=5, prune=True), bench=_Bench(),
                                      adapter=_Adapter()).delta).any()


def test_reuse_refines_a_coarser_grid_and_checks_the_replay(tmp_path, monkeypatch):
    import asscg.adapters.nuplan_like.tools.intervals as iv

    coarse = analyse_scene(SC, IntervalConfig(every=10), bench=_Bench(), adapter=_Adapter())
    n = _count_rollouts(monkeypatch)
    fine = analyse_scene(SC, IntervalConfig(every=5), bench=_Bench(), adapter=_Adapter(), known=coarse)
    assert n["finish"] == 6  # the candidates 5, 15, ..., 55 only
    assert (fine.candidates, fine.delta) == (lambda r: (r.candidates, r.delta))(
        analyse_scene(SC, IntervalConfig(every=5), bench=_Bench(), adapter=_Adapter()))
    from dataclasses import replace
    with pytest.raises(ValueError, match="does not replay"):
        analyse_scene(SC, IntervalConfig(every=5), bench=_Bench(), adapter=_Adapter(),
                      known=replace(coarse, base_score=12.0))
    with pytest.raises(ValueError, match="offered for"):
        analyse_scene(SC, IntervalConfig(every=5), bench=_Bench(), adapter=_Adapter(),
                      known=replace(coarse, scene_id="toy/9"))

    # through analyse_scenes: a threshold change refuses the reuse, an old file without 'prune' is accepted
    def toy_one(job):
        scenario, cfg, known = job
        from dataclasses import asdict
        return asdict(analyse_scene(scenario, IntervalConfig(**cfg), bench=_Bench(), adapter=_Adapter(),
                                    known=iv._from_dict(known) if known else None))

    monkeypatch.setattr(iv, "_analyse_one", toy_one)
    iv.analyse_scenes([SC], tmp_path / "coarse", IntervalConfig(every=10), executor="serial")
    f = tmp_path / "coarse" / "scenes" / "toy_0.json"
    import json
    d = json.loads(f.read_text())
    del d["config"]["prune"]  # written before the field existed
    f.write_text(json.dumps(d))
    n["finish"] = 0
    out = iv.analyse_scenes([SC], tmp_path / "fine", IntervalConfig(every=5, prune=True), executor="serial",
                            reuse=tmp_path / "coarse")
    assert n["finish"] == 6 and out[0].failure == fine.failure
    with pytest.raises(ValueError, match="only 'every' and 'prune'"):
        iv.analyse_scenes([SC], tmp_path / "fine2", IntervalConfig(every=5, tau_perf=2.0), executor="serial",
                          reuse=tmp_path / "coarse")


def _straight(cfg, t, action):
    """A straight run from frame 0 of the base schedule with ``action`` forced at frame ``t``."""
    return run_episode(_Bench(), _Adapter(), ForcedAction(make_policy(cfg.base), t, action), SC).score


@pytest.mark.parametrize("base", ["every_10", "first_then_cache", "never"])
def test_fork_rollouts_equal_straight_runs_of_the_forced_schedule(base):
    cfg = IntervalConfig(base=base, every=5)
    res = analyse_scene(SC, cfg, bench=_Bench(), adapter=_Adapter())
    assert res.base_score == run_episode(_Bench(), _Adapter(), make_policy(base), SC).score
    assert base != "never" or res.query_frames == []  # never makes no slow call, not even at frame 0
    for t, d in zip(res.candidates, res.delta):
        if t in res.query_frames:  # the base queried: the rollout is "no query at t"
            assert res.base_score - d == _straight(cfg, t, QCD.CACHE)
        else:
            assert res.base_score + d == _straight(cfg, t, QCD.QUERY)


def test_forced_action_policy():
    p = ForcedAction(make_policy("every_10"), 5, QCD.QUERY)
    assert p.name == "every_10+QUERY@5" and not p.privileged

    class _Inp:
        def __init__(self, frame):
            self.frame = frame

    assert [p.act(_Inp(t)).action for t in (0, 4, 5, 6, 10)] == [QCD.QUERY, QCD.CACHE, QCD.QUERY, QCD.CACHE,
                                                                   QCD.QUERY]
