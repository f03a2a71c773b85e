"""score_episode: the formula, running per-frame values, shaping terms, aggregation and speed."""


import numpy as np
import pytest
from test_metrics_helpers import DT, episode, ego_const, ego_from_xy, road, times, track

from asscg.adapters.nuplan_like.world.lanemap import Lane, LaneMap
from asscg.adapters.nuplan_like.metrics import (
    COMPONENT_KEYS, PER_FRAME_KEYS, aggregate, combine, score_episode, shaping_terms,
)
from asscg.adapters.nuplan_like.world.states import AgentStates, EpisodeStates, ExpertRoute
from asscg.core.protocols import ScoreBreakdown


def test_score_formula_hand_computed():
    comps = {"no_ego_at_fault_collisions": 0.5, "drivable_area_compliance": 1.0, "ego_is_making_progress": 1.0,
             "driving_direction_compliance": 0.5, "ego_progress_along_expert_route": 0.8,
             "time_to_collision_within_bound": 0.0, "speed_limit_compliance": 0.9, "ego_is_comfortable": 1.0}
    # 100 * 0.5 * 0.5 * (5*0.8 + 5*0 + 4*0.9 + 2*1) / 16 = 15
    assert combine(comps) == pytest.approx(15.0)


def test_clean_episode_scores_100():
    n = 150
    ego = ego_const(n, 10.0, x0=0.0)
    expert = ego_const(n, 10.0, x0=0.0)
    res = score_episode(episode(ego, [track(n, 0.0, 7.0, vx=10.0)]), road(3), ExpertRoute(("lane_0",), expert=expert))
    assert tuple(res.components) == COMPONENT_KEYS
    assert res.score == pytest.approx(100.0)
    assert set(res.per_frame) == set(PER_FRAME_KEYS)
    assert isinstance(res.to_breakdown(), ScoreBreakdown)


def _eventful_episode():
    """Speeding, a late front collision and slow progress: several components below 1."""
    n = 150
    v = np.where(np.arange(n) < 60, 17.0, 12.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    ego = ego_from_xy(x, np.zeros(n), vel=np.stack([v, np.zeros(n)], -1), acc=np.zeros((n, 2)), yaw_rate=0.0)
    lead = track(n, x[120] + 4.7, 0.0, kind="static", present=np.arange(n) >= 100)  # a parked object appears
    expert = ego_const(n, 15.0)
    return episode(ego, [lead]), ExpertRoute(("lane_0",), expert=expert)


def test_components_and_running_values():
    st, route = _eventful_episode()
    res = score_episode(st, road(2), route)
    c = res.components
    assert c["no_ego_at_fault_collisions"] == 0.5
    assert c["time_to_collision_within_bound"] == 0.0
    assert 0 < c["speed_limit_compliance"] < 1
    assert 0 < c["ego_progress_along_expert_route"] < 1
    expected = 100 * 0.5 * (5 * c["ego_progress_along_expert_route"] + 4 * c["speed_limit_compliance"] + 2) / 16
    assert res.score == pytest.approx(expected)
    names = {"ttc": "time_to_collision_within_bound", "lim": "speed_limit_compliance",
             "comf": "ego_is_comfortable", "coll": "no_ego_at_fault_collisions",
             "drivable": "drivable_area_compliance", "direct": "driving_direction_compliance",
             "prog": "ego_progress_along_expert_route"}
    for key, comp in names.items():
        assert res.per_frame[key].shape == (st.n_frames,)
        assert res.per_frame[key][-1] == pytest.approx(c[comp]), key
    for key in ("ttc", "coll", "drivable", "direct"):  # once violated, violated for every longer prefix
        assert np.all(np.diff(res.per_frame[key]) <= 0), key
    hit = res.collisions[0].frame
    assert res.collisions[0].collision_type == "stopped_track_collision" and 119 <= hit <= 122
    assert res.per_frame["coll"][hit - 1] == 1.0 and res.per_frame["coll"][hit] == 0.5
    assert res.per_frame["lim"][0] == 1.0 and res.per_frame["lim"].min() < res.per_frame["lim"][-1]


def test_shaping_terms_telescope():
    st, route = _eventful_episode()
    res = score_episode(st, road(2), route)
    terms = shaping_terms(res.per_frame)
    assert terms.potentials.shape == (st.n_frames + 1,)
    assert terms.potentials[0] == pytest.approx(11 / 16)
    pf = res.per_frame
    n_t = 5 * pf["ttc"] + 4 * pf["lim"] + 2 * pf["comf"]
    g_t = pf["coll"] * pf["drivable"] * pf["direct"]
    np.testing.assert_allclose(terms.potentials[1:], n_t * g_t / 16, rtol=1e-6)
    total = np.sum(np.diff(terms.potentials.astype(float))) + terms.terminal  # gamma = 1
    assert total == pytest.approx(res.score / 100 - 11 / 16, abs=1e-6)  # EMP = 1 here
    per_frame_dicts = [{k: float(v[t]) for k, v in pf.items()} for t in range(st.n_frames)]
    again = shaping_terms(per_frame_dicts)
    np.testing.assert_allclose(again.potentials, terms.potentials)
    assert again.terminal == pytest.approx(terms.terminal)
    with pytest.raises(KeyError, match="lacks"):
        shaping_terms({"ttc": pf["ttc"]})


def test_aggregate_means():
    out = aggregate([100.0, 50.0, 0.0, 30.0], ["a", "a", "b", "b"])
    assert out["mean"] == pytest.approx(45.0)
    assert out["per_type"] == {"a": 75.0, "b": 15.0}
    assert out["per_type_n"] == {"a": 2, "b": 2}
    with pytest.raises(ValueError):
        aggregate([1.0], ["a", "b"])


def test_busy_scene_150_frames_20_agents_scores_deterministically():
    """A full-length episode with 20 agents scores to a finite value in [0, 100], identically twice. (Its speed is
    measured by bench/world_speed.py, ``metric_s``, not asserted here.)"""
    n, m = 150, 20
    t = times(n)
    # a gently curving 3-lane road sampled every 2 m
    s = np.linspace(0, 400, 201)
    base = np.stack([s, 8 * np.sin(s / 60)], -1)
    tangent = np.gradient(base, axis=0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], -1) / np.linalg.norm(tangent, axis=1)[:, None]
    lanes = tuple(Lane(f"l{i}", base + 3.5 * i * normal, 3.5, 15.0, roadblock_id="r") for i in range(3))
    lane_map = LaneMap(lanes)
    ex = 10 + 10 * t
    ego = ego_from_xy(ex, 8 * np.sin(ex / 60), heading=np.arctan(8 / 60 * np.cos(ex / 60)))
    rng = np.random.default_rng(0)
    x0, vel, lane = rng.uniform(0, 250, m), rng.uniform(5, 12, m), rng.integers(0, 3, m)
    cx = x0[None] + vel[None] * t[:, None]
    cy = 8 * np.sin(cx / 60) + 3.5 * lane[None]
    agents = AgentStates(np.arange(m), ["vehicle"] * m, np.stack([cx, cy], -1), np.zeros((n, m)),
                         np.stack([np.broadcast_to(vel, (n, m)), np.zeros((n, m))], -1), np.full(m, 4.5),
                         np.full(m, 1.9), np.ones((n, m), bool))
    st = EpisodeStates(ego, agents)
    route = ExpertRoute(("l0",), expert=ego)
    first, again = score_episode(st, lane_map, route), score_episode(st, lane_map, route)
    assert 0.0 <= first.score <= 100.0 and first.score == again.score
    assert first.components == again.components and len(first.components) >= 8
