"""The fast planner's safety-aware mode selection, on hand-built scenes around a real ego."""

import dataclasses

import numpy as np
import pytest
from _helpers import run_frames

from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter
from asscg.adapters.nuplan_like.fastslow.mode_selection import SafetyCheck, braked, first_contact, select_safe
from asscg.adapters.nuplan_like.world.observation import HISTORY_FRAMES, AgentsObs, build_observation
from asscg.adapters.nuplan_like.world.trajectory import Trajectory


@pytest.fixture(scope="module")
def base_obs():
    return build_observation(run_frames("behind_long_vehicle", 3, "idm", frames=3))


def _ego_frame(obs):
    h = float(obs.ego.heading)
    return np.asarray(obs.ego.center_xy, float), np.array([np.cos(h), np.sin(h)]), np.array([-np.sin(h), np.cos(h)])


def _with_agents(obs, agents):
    """``obs`` with only the given agents: (lon [m], lat [m], speed [m/s], decel [m/s^2]) in the ego's frame,
    heading along the ego's; the 2 s history is consistent with the speed and deceleration."""
    c, fwd, left = _ego_frame(obs)
    n, hf = len(agents), HISTORY_FRAMES
    xy, vel, hist = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, hf, 2))
    t_hist = (np.arange(hf) - (hf - 1)) * 0.1  # oldest first, 0 = now
    for i, (lon, lat, v, dec) in enumerate(agents):
        xy[i] = c + lon * fwd + lat * left
        vel[i] = v * fwd
        # s(t) relative to now for a car braking at dec that has speed v now: v t + dec t^2 / 2 (dec < 0 slows)
        hist[i] = xy[i][None] + (v * t_hist + 0.5 * dec * t_hist ** 2)[:, None] * fwd[None]
    heading = np.full(n, float(obs.ego.heading))
    ag = AgentsObs(tuple(f"a{i}" for i in range(n)), ("vehicle",) * n, np.full(n, 4.6), np.full(n, 1.9), xy,
                   heading, vel, hist, np.repeat(heading[:, None], hf, 1), np.ones((n, hf), bool))
    return dataclasses.replace(obs, agents=ag)


def _straight(obs, speed, lat=0.0):
    """An 8 s trajectory at constant ``speed`` along the ego's heading, ending ``lat`` [m] to the left."""
    t = np.arange(17) * 0.5
    rear = np.asarray(obs.ego.rear_xy, float)
    _, fwd, left = _ego_frame(obs)
    shift = lat * np.clip(t / 2.0, 0.0, 1.0)
    xy = rear[None] + (speed * t)[:, None] * fwd[None] + shift[:, None] * left[None]
    return Trajectory(t, xy, np.full(17, float(obs.ego.heading)), obs.scene_id)


def test_clear_road_keeps_the_most_probable_mode(base_obs):
    obs = _with_agents(base_obs, [])
    modes = [_straight(obs, 10.0), _straight(obs, 5.0)]
    traj, info = select_safe(obs, modes, np.array([0.3, 0.7]), SafetyCheck())
    assert info == {"mode": 1, "decel": 0.0, "clear": True}
    assert traj is modes[1]


def test_stopped_car_ahead_swerves_to_a_clear_mode_before_braking(base_obs):
    obs = _with_agents(base_obs, [(20.0, 0.0, 0.0, 0.0)])
    modes = [_straight(obs, 10.0), _straight(obs, 10.0, lat=4.0)]
    first = first_contact(obs, modes, SafetyCheck())
    assert 1.0 < first[0] < 2.5 and np.isinf(first[1])  # the straight mode reaches the car in about 1.5 s
    _, info = select_safe(obs, modes, np.array([0.9, 0.1]), SafetyCheck())
    assert info == {"mode": 1, "decel": 0.0, "clear": True}


def test_stopped_car_ahead_with_no_clear_mode_brakes_just_enough(base_obs):
    obs = _with_agents(base_obs, [(30.0, 0.0, 0.0, 0.0)])
    speed = float(obs.ego.speed)
    modes = [_straight(obs, max(speed, 8.0))]
    traj, info = select_safe(obs, modes, np.array([1.0]), SafetyCheck())
    assert info["clear"] and info["decel"] > 0
    # the mildest clear deceleration: the next milder one of the check collides
    check = SafetyCheck()
    milder = [a for a in check.brake_decels if a < info["decel"]]
    if milder:
        assert np.isfinite(first_contact(obs, [braked(modes[0], speed, milder[-1])], check)[0])
    # braking follows the mode's path and never goes farther along it
    s_mode = np.linalg.norm(modes[0].xy - modes[0].xy[0], axis=1)
    s_braked = np.linalg.norm(traj.xy - traj.xy[0], axis=1)
    assert np.all(s_braked <= s_mode + 1e-9) and s_braked[-1] < s_mode[-1]


def test_unavoidable_contact_takes_the_latest_and_strongest_braking(base_obs):
    obs = _with_agents(base_obs, [(3.5, 0.0, 0.0, 0.0)])  # bumper to bumper: every candidate touches at once
    modes = [_straight(obs, 10.0)]
    _, info = select_safe(obs, modes, np.array([1.0]), SafetyCheck())
    assert not info["clear"] and info["decel"] == max(SafetyCheck().brake_decels)


def test_a_braking_leader_is_forecast_to_stop(base_obs):
    # a leader 12 m ahead at the ego's 10 m/s: at constant velocity it stays ahead, braking at 6 m/s^2 it does not
    cruising = _with_agents(base_obs, [(12.0, 0.0, 10.0, 0.0)])
    braking = _with_agents(base_obs, [(12.0, 0.0, 10.0, -6.0)])
    mode = [_straight(base_obs, 10.0)]
    assert np.isinf(first_contact(cruising, mode, SafetyCheck())[0])
    assert np.isfinite(first_contact(braking, mode, SafetyCheck())[0])


def test_agents_behind_and_out_of_range_are_not_checked(base_obs):
    # a faster car 8 m behind in the lane would run into the ego's box; it is the follower's to avoid
    behind = _with_agents(base_obs, [(-8.0, 0.0, 20.0, 0.0)])
    far = _with_agents(base_obs, [(45.0, 0.0, 0.0, 0.0)])  # beyond the fast planner's 40 m
    mode = [_straight(base_obs, 8.0)]
    assert np.isinf(first_contact(behind, mode, SafetyCheck())[0])
    check = SafetyCheck(horizon_s=8.0)
    assert np.isinf(first_contact(far, mode, check)[0])


@pytest.mark.parametrize("kwargs, field", [({"horizon_s": 0.0}, "horizon_s"), ({"dt_s": -1.0}, "dt_s"),
                                           ({"brake_decels": (4.0, 2.0)}, "brake_decels"),
                                           ({"width_margin_m": -0.1}, "width_margin_m")])
def test_bad_safety_settings_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SafetyCheck(**kwargs)


def test_adapter_mode_selection_option(base_obs):
    with pytest.raises(ValueError, match="mode_selection"):
        FastSlowAdapter(weights=None, slow_budget=0, mode_selection="best")
    learned = FastSlowAdapter(weights=None, slow_budget=0)
    assert learned.mode_selection == "learned"  # weights that do not name one
    safe = FastSlowAdapter(weights=None, slow_budget=0, mode_selection="safe", safety={"horizon_s": 2.0})
    assert safe.safety.horizon_s == 2.0
    obs = _with_agents(base_obs, [(6.0, 0.0, 0.0, 0.0)])
    tokens = safe.encode(obs)
    a, b = learned.plan_fast(obs, tokens, None), safe.plan_fast(obs, tokens, None)
    assert isinstance(b, Trajectory) and b.xy.shape == a.xy.shape



def test_checkpoint_names_its_driving_selection(tmp_path):
    """A checkpoint's own ``mode_selection`` (a promoted planner) comes before its recipe's; an option before both."""
    import torch

    from asscg.adapters.nuplan_like.fastslow.adapter import save_fast_planner
    from asscg.adapters.nuplan_like.fastslow.fast_model import FastPlanner, FastPlannerConfig

    torch.manual_seed(0)
    model = FastPlanner(FastPlannerConfig()).eval()
    save_fast_planner(tmp_path / "recipe", model, {"train_config": {"mode_selection": "safe"}})
    save_fast_planner(tmp_path / "promoted", model, {"train_config": {"mode_selection": "learned"},
                                                     "mode_selection": "safe"})
    assert FastSlowAdapter(weights=tmp_path / "recipe", slow_budget=0).mode_selection == "safe"
    assert FastSlowAdapter(weights=tmp_path / "promoted", slow_budget=0).mode_selection == "safe"
    assert FastSlowAdapter(weights=tmp_path / "promoted", slow_budget=0,
                           mode_selection="learned").mode_selection == "learned"


def test_the_committed_planner_drives_safely():
    committed = FastSlowAdapter()
    assert committed.mode_selection == "safe" and committed.features.n_agents == 16 and committed.slow.budget == 8
