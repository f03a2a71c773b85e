"""Every type generates and runs; unknown types are rejected with the valid list."""

import numpy as np
import pytest
from _helpers import run_frames

from asscg.adapters.nuplan_like.world import scenarios as suite


@pytest.mark.parametrize("scenario_type", suite.SCENARIO_TYPES)
def test_every_type_generates_and_runs(scenario_type):
    w = run_frames(scenario_type, 0, frames=3)
    assert w.route_ids and all(r in w.lanes for r in w.route_ids)
    assert w.setup.scenario_type == scenario_type
    assert np.isfinite(w.snapshots[-1].ego_rear).all()


def test_fourteen_types():
    assert len(suite.SCENARIO_TYPES) == 14 and set(suite.GENERATORS) == set(suite.SCENARIO_TYPES)


def test_variety_within_type():
    params = [suite.generate("high_lateral_acceleration", s).params["radius"] for s in range(4)]
    assert len(set(params)) == 4


def test_attempts_change_the_scene():
    assert suite.scene_seed("changing_lane", 5, 0) != suite.scene_seed("changing_lane", 5, 1)


def test_unknown_type_lists_valid_ones():
    with pytest.raises(suite.UnknownScenarioType) as exc:
        suite.generate("parking_lot", 0)
    assert "parking_lot" in str(exc.value) and "changing_lane" in str(exc.value)


def test_suite_statistics_has_every_type():
    stats = suite.suite_statistics()
    assert set(stats) == set(suite.SCENARIO_TYPES)
    assert all(set(v) == {"scenes", "rejected"} for v in stats.values())
