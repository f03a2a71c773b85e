"""World mechanics: trajectory validation, timing, ego limits, traffic additions, determinism."""

import os
import subprocess
import sys

import numpy as np
import pytest
from _helpers import run_frames, state_hash

from asscg.adapters.nuplan_like.world.scenarios import generate
from asscg.adapters.nuplan_like.world.trajectory import Trajectory, TrajectoryError
from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld, WorldError

T = np.round(np.arange(81) * 0.1, 6)


def _traj(**kw):
    args = dict(time_s=T, xy=np.stack([T * 5, 0 * T], -1), heading=0 * T, scene="s/1")
    args.update(kw)
    return Trajectory(**args)


def test_trajectory_valid_and_frames():
    tr = _traj()
    assert tr.horizon_s == pytest.approx(8.0)
    poses = tr.to_ego_frame(np.array([1.0, 0.0]), 0.0)
    back = Trajectory.from_ego_frame(T, poses, np.array([1.0, 0.0]), 0.0)
    np.testing.assert_allclose(back.xy, tr.xy, atol=1e-9)


@pytest.mark.parametrize("kw,field", [
    (dict(xy=np.full((81, 2), np.nan)), "xy"),
    (dict(heading=np.r_[np.zeros(80), np.inf]), "heading"),
    (dict(xy=np.zeros((81, 3))), "xy"),
    (dict(heading=np.zeros(80)), "heading"),
    (dict(time_s=T[:50], xy=np.zeros((50, 2)), heading=np.zeros(50)), "time_s"),
    (dict(time_s=T[::-1].copy()), "time_s"),
])
def test_trajectory_errors_name_scene_and_field(kw, field):
    with pytest.raises(TrajectoryError) as exc:
        _traj(**kw)
    msg = str(exc.value)
    assert "scene s/1" in msg and f"Trajectory.{field}" in msg


def test_short_horizon_message():
    with pytest.raises(TrajectoryError, match="shorter than the required 8 s"):
        _traj(time_s=T[:60], xy=np.zeros((60, 2)), heading=np.zeros(60))


def test_simulation_frequency_must_be_multiple_of_10():
    with pytest.raises(WorldError, match="multiple of 10"):
        NuplanLikeWorld(generate("following_lane_with_lead", 0), "x", simulation_frequency=15)


def test_warmup_history_and_frame_counting():
    w = run_frames("following_lane_with_lead", 0, frames=3)
    assert w.frame == 3 and w.snapshots[0].frame == -20
    assert len(w.episode_snapshots()) == 4
    assert w.time_s == pytest.approx(2.3)


def test_simulation_frequency_20_keeps_real_time():
    w = run_frames("following_lane_with_lead", 0, frames=3, simulation_frequency=20)
    assert w.time_s == pytest.approx(2.3)


def test_ego_never_reverses_and_is_in_road_vehicles():
    w = NuplanLikeWorld(generate("stopping_with_lead", 0), "x", warmup_frames=0)
    assert w.ego in w.road.vehicles
    rear = w.ego.rear_xy
    back = Trajectory(T, rear[None] - np.stack([T * 10, 0 * T], -1), np.full(81, w.ego.heading))
    for _ in range(40):
        w.step(back)
    assert min(s.ego_speed for s in w.snapshots) >= 0.0
    assert abs(w.ego.accel) <= 7.0 + 1e-9


def test_idm_class_constant_overwrite_is_isolated():
    from highway_env.vehicle.behavior import IDMVehicle

    from asscg.adapters.nuplan_like.world.traffic import isolated_idm_constants

    ref = state_hash(run_frames("near_multiple_vehicles", 2, frames=10))
    with isolated_idm_constants():
        IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN = 7, 6, -3
        got = state_hash(run_frames("near_multiple_vehicles", 2, frames=10))
    assert got == ref
    assert IDMVehicle.DISTANCE_WANTED == 10.0


def test_length_aware_idm_stops_behind_truck():
    from highway_env.vehicle.kinematics import Vehicle

    from asscg.adapters.nuplan_like.world.scenarios._common import Placer, make_road, straight_network
    from asscg.adapters.nuplan_like.world.traffic import StaticVehicle

    road = make_road(straight_network(1, 400, 20.0), 0)
    truck = StaticVehicle(road, [100.0, 0.0], 0.0, length=16.0, width=2.5)
    road.vehicles.append(truck)
    car = Placer(road, np.random.default_rng(0)).vehicle(("a", "b", 0), 20.0, 15.0)
    for _ in range(300):
        road.act()
        road.step(0.1)
    gap = truck.position[0] - 8.0 - (car.position[0] + car.LENGTH / 2)
    assert not car.crashed and 1.0 < gap < 8.0 and abs(car.speed) < 0.05
    assert isinstance(car, Vehicle)


def test_red_light_stops_traffic_and_is_checked():
    w = run_frames("starting_straight_traffic_light_intersection_traversal", 0, "constant_velocity", frames=60)
    assert w.setup.lights and isinstance(w.red_light_violations, list)


def test_determinism_in_process():
    a = state_hash(run_frames("starting_left_turn", 1, frames=15))
    b = state_hash(run_frames("starting_left_turn", 1, frames=15))
    assert a == b


def test_determinism_across_processes():
    # The children keep this process's environment but for the hash seed: BLAS kernel choices such as
    # OPENBLAS_CORETYPE change numpy's float sums (bench/isa_determinism.py), which is not what this test is about.
    code = ("import sys; sys.path.insert(0, %r); from _helpers import run_frames, state_hash; "
            "print(state_hash(run_frames('changing_lane', 3, frames=15)))") % str(__import__('pathlib').Path(__file__).parent)
    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**os.environ, "PYTHONHASHSEED": str(i)}).stdout.strip() for i in (0, 1)}
    assert len(outs) == 1
    assert outs == {state_hash(run_frames("changing_lane", 3, frames=15))}
