"""The fast-slow adapter: features, instruction injection, slow planner, contract, bad inputs, checkpoints."""

import dataclasses

import numpy as np
import pytest
import torch
from _helpers import run_frames

from asscg.adapters.nuplan_like.fastslow import features as fx
from asscg.adapters.nuplan_like.fastslow.fast_model import FastPlanner, FastPlannerConfig, batch_one
from asscg.adapters.nuplan_like.fastslow.adapter import (DEFAULT_SLOW_BUDGET, FastSlowAdapter, load_fast_planner,
                                                         save_fast_planner)
from asscg.adapters.nuplan_like.world.observation import build_observation
from asscg.adapters.nuplan_like.fastslow.slow_planner import GUIDANCE_DIM, DeliberativePlanner
from asscg.adapters.nuplan_like.world.trajectory import Trajectory
from asscg.core.checkpoint import CheckpointMismatch
from asscg.core.protocols import BufferedGuidance, ClosedLoopAdapter, ContractError, Guidance

torch.set_num_threads(1)


def _buffered(guidance, age: int = 0) -> BufferedGuidance:
    """What the buffer hands the fast planner: a query's guidance (or a bare latent), ``age`` frames after it."""
    if isinstance(guidance, Guidance):
        return BufferedGuidance(guidance.latent, 0, age, guidance.payload, guidance.intent)
    return BufferedGuidance(np.asarray(guidance), 0, age)


@pytest.fixture(scope="module")
def obs():
    return build_observation(run_frames("behind_long_vehicle", 3, "idm", frames=3))


@pytest.fixture(scope="module")
def adapter():
    return FastSlowAdapter(weights=None, slow_budget=1)


def test_features_shapes_and_fast_range(obs):
    f = fx.featurize(obs)
    assert f["ego"].shape == (fx.EGO_DIM,) and f["agents"].shape == (fx.N_AGENTS, fx.AGENT_DIM)
    assert f["lanes"].shape == (fx.N_LANES, fx.LANE_DIM) and f["route"].shape == (fx.ROUTE_DIM,)
    d = np.linalg.norm(np.asarray(obs.agents.xy) - np.asarray(obs.ego.center_xy)[None], axis=1)
    assert f["agents_mask"].sum() == min(fx.N_AGENTS, int((d < fx.FAST_RANGE_M).sum()))
    # the fast view is shorter than the observation (which reaches 80 m)
    assert (d >= fx.FAST_RANGE_M).any() or obs.agents.n <= fx.N_AGENTS
    # every lane point it keeps lies within range (in ego coordinates, / POS_SCALE)
    pts = f["lanes"][f["lanes_mask"], : fx.LANE_POINTS * 4].reshape(-1, fx.LANE_POINTS, 4)[..., :2] * fx.POS_SCALE
    assert np.linalg.norm(pts, axis=-1).max() < fx.FAST_RANGE_M + 1e-3


def _on_route_lanes_in_range(obs) -> int:
    o, _, rot = fx._frame(obs)
    return sum(1 for lane in obs.lanes if lane.on_route
               and (np.linalg.norm(fx._to_ego(lane.xy, o, rot), axis=1) < fx.FAST_RANGE_M).sum() >= 2)


def test_feature_version_2_keeps_every_route_lane_at_an_intersection():
    """About 20 lanes lie within 40 m of an intersection: version 1 keeps the 6 nearest and loses a route lane,
    version 2 keeps the route's lanes first (and more lanes and agents)."""
    obs = build_observation(run_frames("starting_right_turn", 20001, "idm", frames=2))
    v1, v2 = fx.featurize(obs, fx.FEATURE_SPECS[1]), fx.featurize(obs, fx.FEATURE_SPECS[2])
    assert v2["agents"].shape == (16, fx.AGENT_DIM) and v2["lanes"].shape == (12, fx.LANE_DIM)
    on_route = fx.LANE_POINTS * 4 + 2  # the lane row's on-route flag
    n_route = _on_route_lanes_in_range(obs)
    assert n_route >= 2 and int(v2["lanes"][v2["lanes_mask"], on_route].sum()) == n_route
    assert int(v1["lanes"][v1["lanes_mask"], on_route].sum()) < n_route
    assert v1["lanes_mask"].sum() == 6 and v2["lanes_mask"].sum() == 12
    # the agents version 1 keeps are version 2's first rows (both nearest first)
    k = int(v1["agents_mask"].sum())
    assert np.array_equal(v1["agents"][:k], v2["agents"][:k])
    with pytest.raises(ValueError, match="feature_version 7.*known: \\[1, 2\\]"):
        FastPlannerConfig(feature_version=7)


def test_feature_version_travels_with_the_checkpoint(tmp_path, obs):
    torch.manual_seed(2)
    m = FastPlanner(FastPlannerConfig(feature_version=2)).eval()
    save_fast_planner(tmp_path / "v2", m, {"train_config": {"slow_budget": 5}})
    adapter = FastSlowAdapter(weights=tmp_path / "v2")
    tok = adapter.encode(obs)
    assert tok.tokens.shape == (fx.FEATURE_SPECS[2].n_tokens, m.cfg.d_model) == (33, m.cfg.d_model)
    # the slow planner the weights learned from, unless another budget is asked for
    assert adapter.slow.budget == 5 and FastSlowAdapter(weights=tmp_path / "v2", slow_budget=1).slow.budget == 1
    assert FastSlowAdapter(weights=None).slow.budget == DEFAULT_SLOW_BUDGET
    # a version-2 checkpoint does not load into a version-1 planner
    from asscg.adapters.nuplan_like.fastslow.adapter import model_meta
    from asscg.core.checkpoint import load_checkpoint

    with pytest.raises(CheckpointMismatch):
        load_checkpoint(tmp_path / "v2", FastPlanner(FastPlannerConfig()), model_meta(FastPlannerConfig()))


def test_injection_zero_init_and_null_path(obs):
    torch.manual_seed(0)
    m = FastPlanner(FastPlannerConfig()).eval()
    f = batch_one(fx.featurize(obs))
    g = torch.randn(1, GUIDANCE_DIM)
    with torch.no_grad():
        t_null, s_null = m(f, None)
        t_g, s_g = m(f, g)
        n = FastPlannerConfig().n_modes
        # tanh(0) = 0 and the free modes never attend to the guided one: they are unchanged at init
        assert torch.allclose(t_null, t_g[:, :n], atol=1e-6) and torch.allclose(s_null, s_g[:, :n], atol=1e-6)
        assert t_null.shape[1] == n and t_g.shape[1] == n + 1  # + the guided mode
        for blk in m.blocks:
            for att in (blk.self_attn, blk.cross_attn):
                assert att.gate.shape == (1, FastPlannerConfig().n_heads, 1, 1)
                att.gate.fill_(0.5)
        t_g2, _ = m(f, g)
        t_null2, _ = m(f, None)
    assert not torch.allclose(t_g2[:, :n], t_null2)  # open gates: the guidance changes the plan
    assert torch.equal(t_null2, t_null)  # the null vector still skips the path


def test_adapter_contract(adapter, obs):
    assert isinstance(adapter, ClosedLoopAdapter)
    tok = adapter.encode(obs)
    assert tok.tokens.shape == (fx.N_TOKENS, adapter.token_dim) and tok.mask[0]
    cues = adapter.cues(obs, tok, None)
    assert cues.vector.shape == (adapter.cue_dim,) == (0,)  # the paper's gate: no cues by default
    assert set(cues.signals) == {"difficulty"}  # uncertainty costs a decoder pass: only when asked for
    g = adapter.query_slow(obs, tok)
    assert isinstance(g, Guidance) and g.latent.shape == (GUIDANCE_DIM,) and g.compute_s > 0 and g.intent
    assert g.payload is not None  # the decision travels with the latent
    for guidance in (None, _buffered(g), _buffered(g, 7)):
        tr = adapter.plan_fast(obs, tok, guidance)
        assert isinstance(tr, Trajectory) and tr.horizon_s >= 8.0 and tr.scene == obs.scene_id
    wide = FastSlowAdapter(model=adapter.model, slow_budget=0, signals=("difficulty", "uncertainty"))
    assert wide.cue_dim == 0 and 0.0 <= wide.cues(obs, tok, _buffered(g)).signals["uncertainty"] <= 1.0


def test_cues_are_switches_and_a_pure_function_of_the_frame(obs):
    ad = FastSlowAdapter(weights=None, slow_budget=0, cues=("difficulty", "uncertainty"))
    assert ad.cue_dim == 2 and FastSlowAdapter(weights=None, slow_budget=0, cues=()).cue_dim == 0
    assert FastSlowAdapter(weights=None, slow_budget=0, cues=("uncertainty",)).cue_dim == 1
    with pytest.raises(ValueError, match="cues"):
        FastSlowAdapter(weights=None, slow_budget=0, cues=("difficulty", "difficulty"))
    with pytest.raises(ValueError, match="cues"):
        FastSlowAdapter(weights=None, slow_budget=0, cues=("confidence",))
    tok = ad.encode(obs)
    g = ad.query_slow(obs, tok)
    first = ad.cues(obs, tok, None)
    assert list(first.vector) == [np.float32(first.signals["difficulty"]), np.float32(first.signals["uncertainty"])]
    ad.plan_fast(obs, tok, _buffered(g, 3))  # what the fast planner ran before does not enter the cues
    again = ad.cues(obs, tok, _buffered(g, 3))
    np.testing.assert_array_equal(first.vector, again.vector)
    assert dict(first.signals) == dict(again.signals)
    # uncertainty: the normalised entropy of the unguided modes at this frame
    _, probs = ad.plan_modes(tok, None)
    ent = -(probs * np.log(np.maximum(probs, 1e-9))).sum() / np.log(len(probs))
    assert first.signals["uncertainty"] == pytest.approx(float(np.clip(ent, 0.0, 1.0)))


def test_bad_guidance_latent(adapter, obs):
    tok = adapter.encode(obs)
    with pytest.raises(ContractError, match=r"shape \[32\], got \(31,\)"):
        adapter.plan_fast(obs, tok, _buffered(np.zeros(31, np.float32)))
    with pytest.raises(ContractError, match="NaN"):
        adapter.plan_fast(obs, tok, _buffered(np.full(GUIDANCE_DIM, np.nan, np.float32)))


def test_nan_observation_is_a_clear_error(adapter, obs):
    hist = np.array(obs.ego.history)
    hist[3, 2] = np.nan
    bad = dataclasses.replace(obs, ego=dataclasses.replace(obs.ego, history=hist))
    with pytest.raises(ContractError, match=r"ego\.history contains NaN"):
        adapter.encode(bad)
    xy = np.array(obs.agents.xy)
    xy[0, 0] = np.inf
    bad = dataclasses.replace(obs, agents=dataclasses.replace(obs.agents, xy=xy))
    with pytest.raises(ContractError, match=r"agents\.xy"):
        adapter.encode(bad)


def test_slow_budget_scales_search(obs):
    small = DeliberativePlanner(budget=0).plan(obs)
    big = DeliberativePlanner(budget=3).plan(obs)
    assert big.n_evaluated > 2 * small.n_evaluated
    with pytest.raises(ValueError, match="budget"):
        DeliberativePlanner(budget=-1)


def test_slow_perception_noise_and_occlusion(obs):
    sp = DeliberativePlanner(noise_per_m=0.05)
    a, b = sp.perceive(obs), sp.perceive(obs)
    np.testing.assert_array_equal(a.xy, b.xy)  # deterministic per (scene, frame)
    later = dataclasses.replace(obs, frame=obs.frame + 1)
    assert not np.allclose(sp.perceive(later).xy, a.xy)  # fresh sensor noise at another frame
    clean = DeliberativePlanner(noise_per_m=0.0).perceive(obs)
    err = np.linalg.norm(a.xy - clean.xy, axis=1) if a.n == clean.n else None
    if err is not None and clean.n > 1:
        dist = np.linalg.norm(clean.xy - np.asarray(obs.ego.center_xy)[None], axis=1)
        assert err[np.argmax(dist)] >= 0.0 and np.mean(err) > 0.0
    # a truck 15 m ahead hides a car 35 m ahead in the same lane
    h = float(obs.ego.heading)
    fwd = np.array([np.cos(h), np.sin(h)])
    c = np.asarray(obs.ego.center_xy)
    ag = obs.agents
    n = 2
    mk = lambda arr_like, vals: np.asarray(vals, float)  # noqa: E731
    agents = dataclasses.replace(ag, ids=("truck", "car"), kind=("vehicle", "vehicle"),
                                 length=mk(None, [12.0, 4.5]), width=mk(None, [2.5, 1.8]),
                                 xy=np.stack([c + 15 * fwd, c + 35 * fwd]), heading=np.full(n, h),
                                 velocity=np.stack([5 * fwd, 5 * fwd]),
                                 history_xy=np.zeros((n, ag.history_xy.shape[1], 2)),
                                 history_heading=np.zeros((n, ag.history_xy.shape[1])),
                                 history_valid=np.ones((n, ag.history_xy.shape[1]), bool))
    per = DeliberativePlanner(noise_per_m=0.0).perceive(dataclasses.replace(obs, agents=agents))
    assert per.ids == ("truck",) and per.occluded == 1
    per = DeliberativePlanner(noise_per_m=0.0, long_vehicle_m=20.0).perceive(dataclasses.replace(obs, agents=agents))
    assert per.ids == ("truck", "car")


def test_checkpoint_round_trip_and_mismatch(tmp_path, obs):
    torch.manual_seed(1)
    m = FastPlanner(FastPlannerConfig()).eval()
    save_fast_planner(tmp_path / "fp", m)
    m2, meta = load_fast_planner(tmp_path / "fp")
    f = batch_one(fx.featurize(obs))
    with torch.no_grad():
        assert torch.equal(m(f)[0], m2(f)[0])
    assert meta["model"] == "nuplan_like_fast_planner"
    import json

    meta_path = tmp_path / "fp.json"
    d = json.loads(meta_path.read_text())
    d["feature_dims"]["agent"] += 1
    meta_path.write_text(json.dumps(d))
    with pytest.raises(CheckpointMismatch, match="feature_dims"):
        load_fast_planner(tmp_path / "fp")
    with pytest.raises(FileNotFoundError, match="fastslow.training"):
        load_fast_planner(tmp_path / "missing")


class _RaisingSlow(DeliberativePlanner):
    def plan(self, obs):
        raise RuntimeError("slow planner exploded")


def test_slow_failure_falls_back_and_loop_continues():
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
    from asscg.core.policies import make_policy
    from asscg.core.protocols import Scenario
    from asscg.core.runner import run_episode

    bench = NuplanLikeBenchmark(use_cache=False)
    bench.n_frames = 6  # a short prefix: the episode is then scored as incomplete, but every frame ran
    ad = FastSlowAdapter(weights=None, slow=_RaisingSlow(budget=0))
    sc = Scenario("following_lane_with_lead/2", "following_lane_with_lead", 2)
    bench._compute_expert = lambda stype, seed: _cheap_record(stype, seed)
    ep = run_episode(bench, ad, make_policy("always"), sc)
    assert len(ep.frames) == 6
    assert all("slow planner exploded" in f.slow_error for f in ep.frames)
    assert all(f.used == "drop" for f in ep.frames)  # nothing ever landed in the buffer: DROP (documented)
    assert ep.failed and "incomplete" in ep.result.reason


def _cheap_record(stype, seed):
    from asscg.adapters.nuplan_like.benchmark import ExpertRecord

    return ExpertRecord(stype, seed, 0, 0, False, None)


def test_route_frame_round_trip(obs):
    from asscg.adapters.nuplan_like.fastslow.adapter import route_frame_target, route_frame_trajectory

    s = np.linspace(3.0, 90.0, 16)
    d = np.linspace(0.2, 1.5, 16)
    h = np.interp(s, obs.route_s, obs.route_heading)
    xy = np.stack([np.interp(s, obs.route_s, obs.route_xy[:, 0]) - d * np.sin(h),
                   np.interp(s, obs.route_s, obs.route_xy[:, 1]) + d * np.cos(h)], -1)
    target = route_frame_target(obs, xy, h + 0.05)
    np.testing.assert_allclose(target[:, 0] * 20.0, s, atol=0.05)
    np.testing.assert_allclose(target[:, 1] * 2.0, d, atol=0.05)
    tr = route_frame_trajectory(obs, target)
    np.testing.assert_allclose(tr.xy[1:], xy, atol=0.1)
    assert tr.time_s[0] == 0.0 and tr.horizon_s == 8.0
    np.testing.assert_allclose(tr.xy[0], obs.ego.rear_xy)
    back = target.copy()
    back[5, 0] = 0.0  # progress never decreases
    assert np.all(np.diff(route_frame_trajectory(obs, back).xy[1:, 0] * np.cos(h[0])
                          + route_frame_trajectory(obs, back).xy[1:, 1] * np.sin(h[0])) > -1e-6)


def test_guided_mode_starts_on_the_slow_plan(obs):
    """At init the guided mode is exactly the slow plan read back from the latent (zero residual head)."""
    from asscg.adapters.nuplan_like.fastslow.fast_model import slow_plan_anchor
    from asscg.adapters.nuplan_like.fastslow.adapter import OUT_SCALE
    from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner, encode_decision

    torch.manual_seed(0)
    m = FastPlanner(FastPlannerConfig()).eval()
    dec = DeliberativePlanner(budget=0).plan(obs)
    z = torch.as_tensor(encode_decision(dec, obs))[None]
    with torch.no_grad():
        traj, _ = m(batch_one(fx.featurize(obs)), z)
    a = slow_plan_anchor(z)
    assert torch.equal(traj[0, -1], a[0])
    # the anchor's progress matches the decision's own plan at 8 s within a trapezoid step's error
    s8 = float(a[0, -1, 0]) * OUT_SCALE[0]
    assert abs(s8 - float(dec.s[-1])) < 0.05 * max(float(dec.s[-1]), 1.0) + 1.0
    # no guided mode without a model that has one
    m2 = FastPlanner(FastPlannerConfig(guided_mode=False)).eval()
    with torch.no_grad():
        assert m2(batch_one(fx.featurize(obs)), z)[0].shape[1] == FastPlannerConfig().n_modes


def test_stage_iii_guidance_mix_and_first_latents():
    """Fresh / stale (same episode, earlier) / first-of-episode / null guidance in stage (iii)."""
    from asscg.adapters.nuplan_like.fastslow.training import _guidance_batch, first_latents

    ep = np.repeat([0, 1, 2], 10).astype(np.int32)
    lat = np.arange(30, dtype=np.float32)[:, None].repeat(GUIDANCE_DIM, 1)
    frame = np.tile(np.arange(10) * 3, 3).astype(np.int32)  # labels every 3 frames
    data = {"latent": lat, "episode": ep, "frame": frame}
    first, first_age = first_latents(data)
    assert np.array_equal(first[:, 0], np.repeat([0, 10, 20], 10)) and np.array_equal(first_age, frame)
    rng = np.random.default_rng(0)
    idx = np.arange(30).repeat(20)
    g, null, age = _guidance_batch(data, idx, rng, 0.3, 0.3, 4, p_first=0.2)
    src = g[:, 0].astype(int)
    assert np.all(ep[src] == ep[idx])  # never another episode's latent
    assert np.all((src <= idx) & (src >= idx - 4) | (src == ep[idx] * 10))  # fresh, recent or the first
    assert 0.1 < null.mean() < 0.3 and np.any(src == ep[idx] * 10)
    assert np.array_equal(age, frame[idx] - frame[src])  # the true age of whichever latent was drawn [frames]


def test_age_input_starts_as_the_age_blind_planner_and_a_cached_latent_reaches_it_with_its_age(obs):
    from asscg.adapters.nuplan_like.fastslow.training import with_age_input

    torch.manual_seed(0)
    blind = FastPlanner(FastPlannerConfig()).eval()
    aged = with_age_input(blind).eval()
    assert aged.cfg.age_input and not blind.cfg.age_input
    f = batch_one(fx.featurize(obs))
    z = torch.randn(1, GUIDANCE_DIM)
    with torch.no_grad():
        ref = blind(f, z)
        for a in (0.0, 40.0, 149.0):  # the new age column starts at zero: same output at any age
            out = aged(f, z, torch.tensor([a]))
            assert torch.allclose(out[0], ref[0], atol=1e-6) and torch.allclose(out[1], ref[1], atol=1e-6)
        aged.guidance_adapter[0].weight.data[:, -1] = 1.0  # once trained, the age changes the plan
        assert not torch.allclose(aged(f, z, torch.tensor([0.0]))[1], aged(f, z, torch.tensor([100.0]))[1])  # scores
    seen = []

    def spy(ad):
        real = ad.plan_modes
        ad.plan_modes = lambda tokens, g, age=0: (seen.append((g is None, int(age))), real(tokens, g, age))[1]
        return ad

    ad = spy(FastSlowAdapter(model=aged, slow_budget=1))
    tok = ad.encode(obs)
    g = ad.query_slow(obs, tok)
    later = dataclasses.replace(obs, frame=obs.frame + 25)
    ad.plan_fast(later, ad.encode(later), BufferedGuidance(g.latent, obs.frame, 25, g.payload))
    ad.plan_fast(obs, tok, _buffered(g))
    ad.plan_fast(later, ad.encode(later), None)
    assert seen == [(False, 25), (False, 0), (True, 0)]  # the buffer's age reaches the decoder; null: age 0
    seen.clear()
    spy(FastSlowAdapter(model=blind, slow_budget=1)).plan_fast(later, ad.encode(later), _buffered(g, 25))
    assert seen == [(False, 0)]  # age-blind weights are never shown an age
    twin = ad.fork()
    assert twin.model is ad.model and twin.slow is ad.slow  # no per-episode state to copy


def test_age_input_checkpoint_round_trip_and_old_weights_still_load(tmp_path, obs):
    from asscg.adapters.nuplan_like.fastslow.training import with_age_input

    assert "age_input" not in FastPlannerConfig().to_dict()  # weights saved before the field keep loading
    with pytest.raises(ValueError, match="age_gate needs age_input"):
        FastPlannerConfig(age_gate=True)
    aged = with_age_input(FastPlanner(FastPlannerConfig()))
    save_fast_planner(tmp_path / "aged", aged)
    back, meta = load_fast_planner(tmp_path / "aged")
    assert back.cfg.age_input and meta["planner_config"]["age_input"] is True
    with pytest.raises(CheckpointMismatch):  # an age-blind model refuses the age-input weights
        from asscg.core.checkpoint import load_checkpoint
        from asscg.adapters.nuplan_like.fastslow.adapter import model_meta
        blind = FastPlanner(FastPlannerConfig())
        load_checkpoint(tmp_path / "aged", blind, model_meta(blind.cfg))


def _short_bench(n_frames: int = 60):
    """The benchmark on a prefix of the episode (scored as incomplete; every frame of it runs and is labelled),
    without the expert rollout (attempt 0)."""
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark

    bench = NuplanLikeBenchmark(use_cache=False)
    bench.n_frames = n_frames
    bench._compute_expert = lambda stype, seed: _cheap_record(stype, seed)
    return bench


def test_guided_aggregation_drives_with_cached_guidance_of_the_right_age():
    """Stage-(iii) aggregation: the guided planner drives, querying every K frames; ages count up between queries."""
    from asscg.adapters.nuplan_like.fastslow.training import collect_scene, with_age_input
    from asscg.core.protocols import Scenario

    torch.manual_seed(0)
    driver = FastSlowAdapter(model=with_age_input(FastPlanner(FastPlannerConfig())).eval(), slow_budget=1)
    seen = []
    plan_modes = driver.plan_modes
    driver.plan_modes = lambda tokens, g, age=0: (seen.append((g is None, int(age))), plan_modes(tokens, g, age))[1]
    bench = _short_bench(60)
    d = collect_scene(bench, Scenario("following_lane_with_lead/0", "following_lane_with_lead", 0), 5,
                      DeliberativePlanner(budget=1), driver, query_every=25)
    guided = [a for none, a in seen if not none]
    assert len(guided) == bench.n_frames and not any(none for none, _ in seen)  # no uncertainty signal asked for
    assert guided == [t % 25 for t in range(bench.n_frames)]  # cached between the queries, fed with its age
    assert list(d["frame"]) == list(range(0, 60, 5)) and d["latent"].shape == (12, GUIDANCE_DIM)
    assert len(d["target"]) == len(d["frame"]) == len(d["ego"])
    seen.clear()  # alone (stage i): never a latent, and no slow call
    driver.query_slow = lambda *a: pytest.fail("the unguided driver queried the slow planner")
    collect_scene(_short_bench(10), Scenario("following_lane_with_lead/0", "following_lane_with_lead", 0), 5,
                  DeliberativePlanner(budget=0), driver)
    assert seen == [(True, 0)] * 10  # the unguided plan, once per frame


def test_expert_labels_plan_once_per_frame_and_the_expert_drives_with_that_plan(monkeypatch):
    """The expert keeps state between calls: it plans once per frame, and (driver None) that plan both labels the
    frame and drives it -- the states are those of the expert driving the world alone."""
    from _helpers import state_hash

    from asscg.adapters.nuplan_like.fastslow.training import collect_scene
    from asscg.adapters.nuplan_like.planners.expert import ExpertPlanner
    from asscg.core.protocols import Scenario

    calls: dict[int, list[int]] = {}
    real = ExpertPlanner.plan

    def counted(self, priv):
        calls.setdefault(id(self), []).append(int(priv.observation.frame))
        return real(self, priv)

    monkeypatch.setattr(ExpertPlanner, "plan", counted)
    bench = _short_bench(40)
    d = collect_scene(bench, Scenario("following_lane_with_lead/0", "following_lane_with_lead", 0), 4,
                      DeliberativePlanner(budget=0))
    assert list(calls.values()) == [list(range(40))]  # one expert, one call per frame
    monkeypatch.setattr(ExpertPlanner, "plan", real)
    assert state_hash(bench.world) == state_hash(run_frames("following_lane_with_lead", 0, "expert", frames=40))
    assert list(d["frame"]) == list(range(0, 40, 4)) and d["target"].shape == (10, 16, 3)


def test_age_gate_fades_stale_guidance_to_the_unguided_planner(obs):
    from asscg.adapters.nuplan_like.fastslow.training import with_age_input

    torch.manual_seed(0)
    base = FastPlanner(FastPlannerConfig())
    for blk in base.blocks:  # open the injection paths, as a trained planner has them
        blk.self_attn.gate.data.fill_(0.5)
        blk.cross_attn.gate.data.fill_(0.5)
    m = with_age_input(base, age_gate=True).eval()
    f = batch_one(fx.featurize(obs))
    z = torch.randn(1, GUIDANCE_DIM)
    with torch.no_grad():
        assert 0.95 < float(m.trust(torch.tensor([0.0]), 1)) and float(m.trust(torch.tensor([149.0]), 1)) > 0.9
        null_traj, null_logits = m(f, None)
        fresh = m(f, z, torch.tensor([0.0]))
        assert not torch.allclose(fresh[0][:, :6], null_traj, atol=1e-4)  # fresh guidance changes the free modes
        m.age_gate.data = torch.tensor([0.0, 10.0])  # learned: fade fast with age
        old = m(f, z, torch.tensor([149.0]))
        assert float(m.trust(torch.tensor([149.0]), 1)) < 1e-4
        assert torch.allclose(old[0][:, :6], null_traj, atol=1e-4)  # free modes = the unguided planner
        probs = torch.softmax(old[1], -1)[0]
        assert float(probs[6]) < 1e-3  # and the guided mode is (almost) never chosen


def test_reanchored_guidance_reads_the_cached_decision_from_now(obs):
    """Re-anchoring: fresh guidance is the answered latent; cached guidance is the same decision read from the time
    elapsed since its query (speeds shift by the elapsed time and hold at the plan's end), and the adapter hands
    exactly that to the decoder. Without the option the cached latent is replayed as answered."""
    from asscg.adapters.nuplan_like.fastslow.slow_planner import encode_decision
    from asscg.core.protocols import Scenario

    ad = FastSlowAdapter(weights=None, slow_budget=1, reanchor=True)
    ad.reset(Scenario("x/0", "x", 0))
    answer = ad.query_slow(obs, ad.encode(obs))
    g, dec = answer.latent, answer.payload  # the decision travels in the guidance's payload
    np.testing.assert_array_equal(encode_decision(dec, obs), g)
    shifted = encode_decision(dec, obs, elapsed_s=1.0)
    np.testing.assert_allclose(shifted[9:23], g[11:25], atol=1e-6)  # v at 0.5 s steps, two steps on
    past_end = encode_decision(dec, obs, elapsed_s=30.0)
    np.testing.assert_allclose(past_end[9:25], np.float32(dec.v[-1] / 10.0), atol=1e-6)  # held at the 8 s value
    np.testing.assert_array_equal(past_end[:7], g[:7])  # the manoeuvre itself does not change

    seen = []
    real = ad.plan_modes
    ad.plan_modes = lambda tokens, guidance, age=0: (seen.append(np.array(guidance)), real(tokens, guidance, age))[1]
    later = dataclasses.replace(obs, frame=obs.frame + 10)
    ad.plan_fast(obs, ad.encode(obs), _buffered(answer))
    ad.plan_fast(later, ad.encode(later), _buffered(answer, 10))  # re-anchored from the payload's decision
    np.testing.assert_array_equal(seen[0], g)
    np.testing.assert_allclose(seen[1], encode_decision(dec, later, elapsed_s=1.0), atol=1e-6)
    ad.plan_fast(later, ad.encode(later), _buffered(g, 10))  # a bare latent has no decision to re-anchor: as is
    np.testing.assert_array_equal(seen[2], g)
    ad.reanchor = False
    ad.plan_fast(later, ad.encode(later), _buffered(answer, 10))
    np.testing.assert_array_equal(seen[3], g)


def test_cached_guidance_past_its_horizon_is_the_null_vector(obs):
    from asscg.core.protocols import Scenario

    with pytest.raises(ValueError, match="guidance_horizon_s"):
        FastSlowAdapter(weights=None, slow_budget=0, guidance_horizon_s=0.0)
    ad = FastSlowAdapter(weights=None, slow_budget=0, guidance_horizon_s=4.0)
    ad.reset(Scenario("x/0", "x", 0))
    answer = ad.query_slow(obs, ad.encode(obs))
    g = answer.latent
    seen = []
    real = ad.plan_modes
    ad.plan_modes = lambda tokens, guidance, age=0: (seen.append(guidance), real(tokens, guidance, age))[1]
    for later in (40, 41):  # 4.0 s still counts, 4.1 s has run out
        o = dataclasses.replace(obs, frame=obs.frame + later)
        ad.plan_fast(o, ad.encode(o), _buffered(answer, later))
    np.testing.assert_array_equal(seen[0], g)
    assert seen[1] is None


def test_training_collection_caches_each_scene_and_resumes(tmp_path, monkeypatch):
    """Each training scene is labelled into its own file: a rerun labels only what is missing, expert-driven rounds
    are shared across training scales, and another driving planner gets another folder."""
    from asscg.adapters.nuplan_like.fastslow import training

    monkeypatch.setenv("ASSCG_CACHE", str(tmp_path))
    labelled: list[str] = []

    def fake_scene(bench, scenario, stride, slow, driver=None, query_every=None, spec=None):
        labelled.append(scenario.scene_id)
        n = 3
        return {"frame": np.arange(n, dtype=np.int32) * stride, "target": np.full((n, 16, 3), scenario.seed, np.float32),
                "latent": np.zeros((n, GUIDANCE_DIM), np.float32)}

    monkeypatch.setattr(training, "collect_scene", fake_scene)
    small = training.FastTrainConfig(max_per_type=1, stride=3, executor="serial")
    d1 = training.collect(small, 0, None)
    assert len(labelled) == 14 and len(d1["frame"]) == 42
    assert sorted(set(d1["episode"].tolist())) == list(range(14))
    labelled.clear()
    big = dataclasses.replace(small, max_per_type=2)  # the first scene of each type is already there
    d2 = training.collect(big, 0, None)
    assert len(labelled) == 14 and len(d2["frame"]) == 84
    folder = next((tmp_path / "nuplan_like" / "fastslow_data").rglob("expert_*"))
    victim = sorted(folder.iterdir())[0]
    victim.unlink()  # an interrupted round: only the missing scene is labelled again
    labelled.clear()
    d3 = training.collect(big, 0, None)
    assert labelled == [victim.name.replace("__", "/")[: -len(".npz")]]
    assert all(np.array_equal(d2[k], d3[k]) for k in d2)
    labelled.clear()  # a fast planner drives: its own folder, keyed by its weights, saved for the workers
    torch.manual_seed(0)
    driver = FastSlowAdapter(model=FastPlanner(FastPlannerConfig()).eval(), slow_budget=0)
    d4 = training.collect(small, 1, driver)
    assert len(labelled) == 14 and set(d4["episode"].tolist()) == set(range(1000, 1014))
    assert len(list((tmp_path / "nuplan_like" / "fastslow_data").rglob("fast_*"))) == 1
    # the same weights driving with the safety-aware mode selection reach other states: another folder, and the
    # workers rebuild the driver with that selection
    drivers: list[str] = []
    monkeypatch.setattr(training, "collect_scene",
                        lambda bench, scenario, stride, slow, driver=None, *a, **k:
                        drivers.append(driver.mode_selection) or fake_scene(bench, scenario, stride, slow))
    training._driver.cache_clear()
    safe = FastSlowAdapter(model=driver.model, slow_budget=0, mode_selection="safe")
    training.collect(small, 1, safe)
    assert drivers == ["safe"] * 14
    assert len(list((tmp_path / "nuplan_like" / "fastslow_data").rglob("fast_*"))) == 2
    with pytest.raises(ValueError, match="executor must be one of"):
        training.FastTrainConfig(executor="threads")
    with pytest.raises(ValueError, match="mode_selection must be one of"):
        training.FastTrainConfig(mode_selection="best")
    with pytest.raises(ValueError, match="threads must be >= 1, got 0"):
        training.FastTrainConfig(threads=0)
    with pytest.raises(ValueError, match="drive_with must be None or one of"):
        training.FastTrainConfig(drive_with="best")


def test_stage_i_resumes_at_the_interrupted_aggregation_round(tmp_path, monkeypatch):
    """A run killed while an aggregation round labels its scenes resumes there: round 0 is not trained again, the
    earlier rounds' data come back from disk, and the round is finished with the planner that started it."""
    from asscg.adapters.nuplan_like.fastslow import training

    monkeypatch.setenv("ASSCG_CACHE", str(tmp_path))

    class Killed(Exception):
        pass

    labelled: list[tuple] = []

    def fake_scene(bench, scenario, stride, slow, driver=None, query_every=None, spec=None):
        labelled.append((scenario.scene_id, driver is None))
        return {"frame": np.arange(3, dtype=np.int32) * stride, "target": np.zeros((3, 16, 3), np.float32),
                "latent": np.zeros((3, GUIDANCE_DIM), np.float32)}

    kill_round = {"r": 2}
    real_collect = training.collect

    def collect(cfg, r, driver, query_every=None, executor=None, record=None):
        if r == kill_round["r"]:
            raise Killed
        return real_collect(cfg, r, driver, query_every, executor, record)

    stages: list[tuple] = []

    def fake_train_stage(model, data, cfg, *, guided, epochs):
        stages.append((guided, epochs, len(data["frame"])))
        if guided:
            raise Killed  # stop before stage (iii): only stage (i) is under test
        with torch.no_grad():  # a trained planner differs from the one before (its weights key the next round)
            next(model.parameters()).add_(1.0)
        return [0.0]

    monkeypatch.setattr(training, "collect_scene", fake_scene)
    monkeypatch.setattr(training, "collect", collect)
    monkeypatch.setattr(training, "train_stage", fake_train_stage)
    cfg = training.FastTrainConfig(max_per_type=1, stride=50, dagger_rounds=2, epochs_i=4, executor="serial",
                                   out=str(tmp_path / "fp"), slow_budget=0)
    threads = torch.get_num_threads()
    with pytest.raises(Killed):
        training.train(cfg)
    assert torch.get_num_threads() == threads  # the caller's thread count is restored, also after a failure
    assert stages == [(False, 4, 42), (False, 5, 84)]  # round 0, round 1; round 2 killed while labelling
    n_labelled = len(labelled)
    stages.clear()
    kill_round["r"] = None
    with pytest.raises(Killed):
        training.train(cfg)
    assert stages == [(False, 5, 126), (True, 30, 126)]  # straight to round 2, then stage (iii)
    assert len(labelled) == n_labelled + 14  # only round 2's scenes were labelled now


def test_a_short_training_stage_runs_and_too_few_samples_are_refused(tmp_path, monkeypatch):
    """One epoch of a few batches trains (the LR schedule of fewer than 20 steps once divided by zero); fewer
    samples than one batch get an error that says what to change."""
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
    from asscg.adapters.nuplan_like.fastslow import features as fx
    from asscg.adapters.nuplan_like.fastslow import training
    from asscg.adapters.nuplan_like.fastslow.fast_model import FastPlanner, FastPlannerConfig
    from asscg.adapters.nuplan_like.fastslow.slow_planner import GUIDANCE_DIM, DeliberativePlanner
    from asscg.adapters.nuplan_like.manifests import seeds_split

    monkeypatch.setenv("ASSCG_CACHE", str(tmp_path))
    scene = seeds_split(1, types=("stopping_with_lead",))[0]
    data = training.collect_scene(NuplanLikeBenchmark(), scene, 10, DeliberativePlanner(budget=0), None, None,
                                  fx.feature_spec(2))
    data["episode"] = np.zeros(len(data["frame"]), np.int32)
    model = FastPlanner(FastPlannerConfig(d_model=32, guidance_dim=GUIDANCE_DIM, feature_version=2))
    cfg = training.FastTrainConfig(batch_size=4, stride=10, feature_version=2, out=str(tmp_path / "fp"))
    for guided in (False, True):
        losses = training.train_stage(model, data, cfg, guided=guided, epochs=1)
        assert len(losses) == 1 and np.isfinite(losses[0])
    with pytest.raises(ValueError, match="15 samples are fewer than one batch .batch_size 64.: label more scenes"):
        training.train_stage(model, data, dataclasses.replace(cfg, batch_size=64), guided=False, epochs=1)
