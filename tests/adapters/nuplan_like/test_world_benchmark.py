"""The benchmark protocol end to end on one light scene, the expert cache, bad plans, incomplete episodes."""

import numpy as np
import pytest

from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
from asscg.adapters.nuplan_like.planners import PlannerAdapter, make_planner
from asscg.adapters.nuplan_like.world.trajectory import TrajectoryError
from asscg.core.policies import make_policy
from asscg.core.protocols import ClosedLoopBenchmark, Scenario
from asscg.core.runner import run_episode

SC = Scenario("high_lateral_acceleration/1", "high_lateral_acceleration", 1, "test")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("expert"))


def _run(bench, name, frames=None):
    """One episode of a reference planner through the core's frame step; ``frames``: stop early."""
    if frames is not None:
        bench.n_frames = frames
    adapter = PlannerAdapter(make_planner(name), bench.privileged_state)
    return run_episode(bench, adapter, make_policy("never"), SC).result


def test_protocol_end_to_end_and_cache(cache):
    bench = NuplanLikeBenchmark(cache_dir=cache)
    assert isinstance(bench, ClosedLoopBenchmark) and bench.n_frames == 150
    res = _run(bench, "idm")
    assert 0 <= res.score <= 100 and not res.failed
    assert "ego_progress_along_expert_route" in res.components and "red_light_compliance" in res.components
    assert set(res.per_frame) >= {"ttc", "lim", "comf", "coll", "drivable", "direct", "prog"}
    assert all(len(v) == 150 for v in res.per_frame.values())
    terms = bench.shaping([{k: float(v[t]) for k, v in res.per_frame.items()} for t in range(150)])
    assert terms.potentials.shape == (151,)
    assert bench.expert_path("high_lateral_acceleration", 1).is_file()
    again = NuplanLikeBenchmark(cache_dir=cache)
    rec = again.expert_record(SC)
    np.testing.assert_array_equal(rec.ego.rear_axle_xy, bench.expert_record(SC).ego.rear_axle_xy)
    assert _run(again, "idm").score == res.score


def test_bad_plans_name_scene_and_field(cache):
    bench = NuplanLikeBenchmark(cache_dir=cache)
    obs = bench.reset(SC, 0)
    t = np.round(np.arange(81) * 0.1, 6)
    with pytest.raises(TrajectoryError, match=r"scene high_lateral_acceleration/1: Trajectory\.xy contains NaN"):
        bench.step({"time_s": t, "xy": np.full((81, 2), np.nan), "heading": np.zeros(81)})
    with pytest.raises(TrajectoryError, match=r"high_lateral_acceleration/1: Trajectory\.xy must have shape"):
        bench.step((t, np.zeros((81, 3)), np.zeros(81)))
    with pytest.raises(TrajectoryError, match="shorter than the required"):
        bench.step((t[:40], np.zeros((40, 2)), np.zeros(40)))
    with pytest.raises(TrajectoryError, match="must be a Trajectory"):
        bench.step(np.zeros((81, 3)))
    assert obs.frame == 0


def test_incomplete_episode_is_failed_not_dropped(cache):
    bench = NuplanLikeBenchmark(cache_dir=cache)
    res = _run(bench, "constant_velocity", frames=10)
    assert res.failed and res.score == 0 and "incomplete" in res.reason


def test_scenarios_splits():
    bench = NuplanLikeBenchmark(max_per_type=1)
    assert len(bench.scenarios("train")) == 14
    assert len(bench.scenarios("seeds:3")) == 14
