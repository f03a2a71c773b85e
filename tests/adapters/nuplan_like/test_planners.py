"""Reference planners: valid 8 s trajectories, the adapter contract, and (slow) full episodes for every type."""

import pytest
from _helpers import run_frames

from asscg.adapters.nuplan_like.planners import PLANNERS, Planner, PlannerAdapter, make_planner
from asscg.core.protocols import ClosedLoopAdapter


@pytest.mark.parametrize("name", sorted(PLANNERS))
@pytest.mark.parametrize("scenario_type", ["starting_left_turn", "waiting_for_pedestrian_to_cross"])
def test_planner_trajectories(name, scenario_type):
    from asscg.adapters.nuplan_like.world.observation import build_observation, build_privileged

    w = run_frames(scenario_type, 1, name, frames=3)
    p = make_planner(name)
    assert isinstance(p, Planner)
    tr = p.plan(build_privileged(w) if p.privileged else build_observation(w))
    assert tr.horizon_s >= 8.0 and tr.scene == w.scene_id


def test_unknown_planner():
    with pytest.raises(KeyError, match="valid"):
        make_planner("nope")


def test_planner_adapter_contract():
    a = PlannerAdapter(make_planner("idm"))
    assert isinstance(a, ClosedLoopAdapter)
    with pytest.raises(ValueError, match="privileged"):
        PlannerAdapter(make_planner("expert"))


@pytest.mark.slow
def test_all_types_all_planners_150_frames(tmp_path):
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
    from asscg.adapters.nuplan_like.world.scenarios import SCENARIO_TYPES
    from asscg.core.policies import make_policy
    from asscg.core.protocols import Scenario
    from asscg.core.runner import run_episode

    bench = NuplanLikeBenchmark(cache_dir=str(tmp_path))
    for t in SCENARIO_TYPES:
        sc = Scenario(f"{t}/0", t, 0)
        for name in sorted(PLANNERS):
            adapter = PlannerAdapter(make_planner(name), bench.privileged_state)
            ep = run_episode(bench, adapter, make_policy("never"), sc)
            result = ep.result
            assert len(ep.frames) == 150 and 0 <= result.score <= 100 and not result.failed
            assert all(len(v) == 150 for v in result.per_frame.values())
