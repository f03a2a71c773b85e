"""What the world hands to the metrics follows nuplan-devkit (METRIC_VERSION nm-2), on hand-built states:

- the centre acceleration of the devkit's kinematic bicycle: rear-axle acceleration (a, 0) shifted to the centre
  by r (omega^2 + alpha) along the heading, so a constant-speed arc has lateral acceleration 0 (not v omega);
- the history scored is the states at planner calls, one fewer than the expert log (the final state is dropped);
- the filtered acceleration is rounded to 8 decimals before it is differentiated into jerk.
"""

import numpy as np
import pytest
from scipy.signal import savgol_filter
from test_metrics_helpers import DT, ego_from_xy, episode, times

from asscg.adapters.nuplan_like.metrics import METRIC_VERSION, filtered_comfort_signals
from asscg.adapters.nuplan_like.world.ego import EgoParams, EgoVehicle


def _ego(speed: float, steering: float) -> EgoVehicle:
    """A bare bicycle (no road: nothing here needs highway-env's lane lookup) with the steering already set."""
    ego = EgoVehicle(None, [0.0, 0.0], 0.3, speed, EgoParams())
    ego.steering, ego.accel = steering, 0.0
    return ego


def _lon_lat(ego: EgoVehicle, vec: np.ndarray) -> tuple[float, float]:
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    return float(c * vec[0] + s * vec[1]), float(-s * vec[0] + c * vec[1])


def test_constant_speed_arc_has_no_lateral_acceleration():
    v, delta = 10.0, 0.08
    ego = _ego(v, delta)
    for _ in range(5):
        ego.step(DT)
    r, omega = ego.params.rear_axle_to_center, v * np.tan(delta) / ego.params.wheelbase
    assert ego.yaw_rate == pytest.approx(omega) and ego.yaw_accel == pytest.approx(0.0, abs=1e-12)
    lon, lat = _lon_lat(ego, ego.center_acceleration())
    assert lat == pytest.approx(0.0, abs=1e-12)  # the devkit's closed-loop lateral acceleration
    assert lon == pytest.approx(r * omega**2, rel=1e-12)  # a = 0, alpha = 0: only the r omega^2 term
    # the rigid-body convention (nm-1, still what observations carry) gives the centripetal v omega instead
    lon_rigid, lat_rigid = _lon_lat(ego, ego.rigid_center_acceleration())
    assert lat_rigid == pytest.approx(v * omega, rel=1e-12) and lon_rigid == pytest.approx(0.0, abs=1e-12)


def test_longitudinal_acceleration_includes_r_omega_squared_plus_alpha():
    p = EgoParams()
    ego = _ego(10.0, 0.05)
    ego.accel = 1.0
    ego.step(DT)  # speed 10 -> 10.1: yaw rate over the step from the mean speed 10.05
    omega_1 = 10.05 * np.tan(0.05) / p.wheelbase
    ego.steering = 0.09
    ego.step(DT)  # 10.1 -> 10.2
    omega_2 = 10.15 * np.tan(0.09) / p.wheelbase
    alpha = (omega_2 - omega_1) / DT
    assert ego.yaw_accel == pytest.approx(alpha, rel=1e-12)
    lon, lat = _lon_lat(ego, ego.center_acceleration())
    assert lon == pytest.approx(1.0 + p.rear_axle_to_center * (omega_2**2 + alpha), rel=1e-12)
    assert lat == pytest.approx(0.0, abs=1e-12)
    assert alpha > 0.3  # the alpha term is not negligible here (r alpha > 0.4 m/s^2)


def test_world_hands_zero_lateral_acceleration_to_the_metrics():
    from _helpers import run_frames

    world = run_frames("high_lateral_acceleration", 1, "idm", frames=4)
    ego = world.history_states().ego
    lon, lat = ego.lon_lat_acceleration
    np.testing.assert_allclose(lat, 0.0, atol=1e-12)
    snaps = world.history_snapshots()
    # the metrics' acceleration is the devkit's; observations keep the rigid-body one
    np.testing.assert_array_equal(ego.acceleration_xy, np.array([s.ego_acc_devkit for s in snaps]))
    assert np.abs([s.ego_acc for s in snaps]).max() > 0


def test_history_is_the_states_at_planner_calls_one_fewer_than_the_log():
    from _helpers import run_frames

    world = run_frames("following_lane_with_lead", 0, "idm", frames=6)
    log, hist = world.episode_states(), world.history_states()
    assert log.n_frames == 7 and hist.n_frames == 6  # frames 0..6 recorded, the planner called at 0..5
    np.testing.assert_array_equal(hist.ego.time_s, np.arange(6) * DT)
    np.testing.assert_array_equal(hist.ego.center_xy, log.ego.center_xy[:-1])  # the final state is dropped
    np.testing.assert_array_equal(hist.agents.center_xy, log.agents.center_xy[:-1])


def test_benchmark_scores_the_history_against_the_full_expert_log(monkeypatch):
    """The benchmark hands score_states the history and the expert's full log; an ego that drives exactly the
    expert's log so loses the last step's progress (nm-1 scored all 151 states: ratio 1)."""
    from asscg.adapters.nuplan_like import benchmark as bm
    from asscg.adapters.nuplan_like.planners import make_planner
    from asscg.core.protocols import Scenario

    sc = Scenario("high_magnitude_speed/20000", "high_magnitude_speed", 20000, "test")
    bench = bm.NuplanLikeBenchmark(use_cache=False)
    key = bm._scene_id(sc.scenario_type, sc.seed)
    dummy = ego_from_xy(np.arange(3.0), np.zeros(3))
    bench._expert_mem[key] = bm.ExpertRecord(sc.scenario_type, sc.seed, 0, 0, False, dummy)
    bench._counted.add(key)
    obs = bench.reset(sc)
    bench.world.n_frames = 20
    planner = make_planner("idm")
    planner.reset(None)
    while not bench.world.done:
        obs = bench.step(planner.plan(obs)).observation
    log = bench.world.episode_states().ego  # this rollout as the expert's log: frames 0..20
    bench._expert_mem[key] = bm.ExpertRecord(sc.scenario_type, sc.seed, 0, 0, False, log)
    seen = {}
    real = bm.score_states

    def spy(states, lane_map, expert):
        seen.update(states=states, expert=expert)
        return real(states, lane_map, expert)

    monkeypatch.setattr(bm, "score_states", spy)
    result = bench.score()
    assert seen["expert"].n_frames == 21 and seen["states"].n_frames == 20
    np.testing.assert_array_equal(seen["states"].ego.center_xy, log.center_xy[:-1])
    ratio = result.components["ego_progress_along_expert_route"]
    assert 0.9 < ratio < 0.99  # 19 of the 20 steps' progress
    # one running value per step; the last step's state is not in the history, so its value is the final one
    assert all(len(v) == 20 for v in result.per_frame.values())
    assert result.per_frame["prog"][-1] == result.per_frame["prog"][-2] == ratio


def _devkit_jerk(lon: np.ndarray) -> np.ndarray:
    """``extract_ego_jerk`` as the devkit calls scipy: the rounded acceleration filter, then the derivative."""
    acc = np.round(savgol_filter(lon, polyorder=2, window_length=8), 8)
    return np.round(savgol_filter(acc, polyorder=2, window_length=15, deriv=1, delta=DT), 8)


def test_jerk_differentiates_the_acceleration_rounded_to_8_decimals():
    n = 60
    rng = np.random.default_rng(7)
    lon = np.cumsum(rng.normal(0.0, 0.05, n)) + rng.normal(0.0, 1e-7, n)  # digits beyond the 8th everywhere
    c, s = np.cos(0.2), np.sin(0.2)
    ego = ego_from_xy(5.0 * times(n), np.zeros(n), heading=np.full(n, 0.2), vel=(5.0, 0.0),
                      acc=np.stack([c * lon, s * lon], -1), yaw_rate=np.zeros(n))
    got = filtered_comfort_signals(episode(ego))["lon_jerk"]
    np.testing.assert_array_equal(got, _devkit_jerk(lon))
    # differentiating the unrounded filter output (nm-1) gives other values at the 8th decimal
    composed = np.round(savgol_filter(savgol_filter(lon, polyorder=2, window_length=8), polyorder=2,
                                      window_length=15, deriv=1, delta=DT), 8)
    assert np.any(composed != got)


def test_metric_version_names_the_conventions():
    assert METRIC_VERSION == "nm-2"
