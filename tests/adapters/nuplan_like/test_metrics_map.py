"""Map-based metrics (drivable area, driving direction, speed limit, progress) and the LaneMap / states types."""

import numpy as np
import pytest
from test_metrics_helpers import DT, EGO_W, episode, ego_const, ego_from_xy, road, times

from asscg.adapters.nuplan_like.world.lanemap import Lane, LaneMap, LaneMapError
from asscg.adapters.nuplan_like.metrics import (
    drivable_area_compliance, driving_direction_compliance, ego_is_making_progress, ego_progress_along_expert_route,
    expert_route_lane_ids, progress_ratio, route_context, speed_limit_compliance,
)
from asscg.adapters.nuplan_like.world.states import AgentStates, EgoStates, EpisodeStates, ExpertRoute, StatesError

# ---------------------------------------------------------------- LaneMap


def test_lanemap_queries():
    m = road(3)
    pts = np.array([[10.0, 0.0], [10.0, 1.8], [10.0, -2.0], [400.0, 0.0]])
    inside = m.lanes_containing(pts)
    assert inside[0].tolist() == [True, False, False]
    assert inside[1].tolist() == [False, True, False]
    assert not inside[2].any() and not inside[3].any()
    np.testing.assert_allclose(m.distance_to_drivable(pts), [0.0, 0.0, 0.25, 50.0])
    s, lat = m.project(pts[:2], "lane_0")
    np.testing.assert_allclose(s, [60.0, 60.0])
    np.testing.assert_allclose(lat, [0.0, 1.8])
    assert not m.connected("lane_0", "lane_1")  # neighbours are not "connected" (devkit)
    assert m.connected("lane_0", "lane_1", include_neighbours=True)
    assert m.speed_limit("lane_2") == 15.0


def test_lanemap_bend_successors_and_connector_limits():
    th = np.linspace(0, np.pi / 2, 40)
    arc = np.stack([20 * np.sin(th), 20 - 20 * np.cos(th)], -1)  # quarter circle from (0,0) heading +x
    lanes = (
        Lane("in", np.array([[-50.0, 0.0], [0.0, 0.0]]), 3.5, speed_limit=10.0, successors=("conn",)),
        Lane("conn", arc, 3.5, is_connector=True, in_intersection=True),
        Lane("out", np.array([[20.0, 20.0], [20.0, 70.0]]), 3.5, speed_limit=20.0, predecessors=("conn",)),
    )
    m = LaneMap(lanes)
    assert m.connected("in", "conn") and m.connected("out", "conn") and not m.connected("in", "out")
    assert m.speed_limit("conn") == 20.0  # devkit: max over incoming and outgoing lanes
    mid = arc[20] + 1.0 * np.array([-np.sin(th[20]), np.cos(th[20])])  # 1 m left of the arc
    assert m.lanes_containing(mid[None])[0].tolist() == [False, True, False]
    assert m.in_intersection(mid[None])[0]
    no_limit = LaneMap((lanes[0], lanes[1], Lane("out", lanes[2].centerline, 3.5, predecessors=("conn",))))
    assert no_limit.speed_limit("conn") is None


def test_lanemap_polygons_and_errors():
    shoulder = np.array([[-50.0, -1.75], [350.0, -1.75], [350.0, -4.75], [-50.0, -4.75]])
    m = road(1, drivable_polygons=(shoulder,))
    np.testing.assert_allclose(m.distance_to_drivable(np.array([[0.0, -3.0], [0.0, -5.0]])), [0.0, 0.25])
    with pytest.raises(LaneMapError, match="unknown successor"):
        LaneMap((Lane("a", np.array([[0.0, 0.0], [1.0, 0.0]]), successors=("zz",)),))
    with pytest.raises(LaneMapError, match="centerline"):
        Lane("a", np.zeros((1, 2)))
    with pytest.raises(LaneMapError, match="duplicate"):
        LaneMap((Lane("a", np.array([[0.0, 0.0], [1.0, 0.0]])),) * 2)


def test_states_validation_names_the_field():
    ego = ego_const(5, 3.0)
    with pytest.raises(StatesError, match="EgoStates.heading"):
        EgoStates(ego.time_s, ego.rear_axle_xy, ego.center_xy, np.zeros(4), ego.velocity_xy, ego.acceleration_xy,
                  ego.yaw_rate, 4.8, 2.0, 1.5)
    bad = ego.velocity_xy.copy()
    bad[2, 0] = np.nan
    with pytest.raises(StatesError, match="EgoStates.velocity_xy contains NaN"):
        EgoStates(ego.time_s, ego.rear_axle_xy, ego.center_xy, ego.heading, bad, ego.acceleration_xy, ego.yaw_rate,
                  4.8, 2.0, 1.5)
    with pytest.raises(StatesError, match="center_xy disagrees"):
        EgoStates(ego.time_s, ego.center_xy, ego.center_xy, ego.heading, ego.velocity_xy, ego.acceleration_xy,
                  ego.yaw_rate, 4.8, 2.0, 1.5)
    with pytest.raises(StatesError, match="AgentStates.kind"):
        AgentStates(["a"], ["truck"], np.zeros((5, 1, 2)), np.zeros((5, 1)), np.zeros((5, 1, 2)), [4.0], [2.0],
                    np.ones((5, 1), bool))
    with pytest.raises(StatesError, match="agents has 4 frames"):
        EpisodeStates(ego, AgentStates.empty(4))
    with pytest.raises(StatesError, match="dt"):
        EpisodeStates(ego, AgentStates.empty(5), dt=0.05)
    # absent entries may be NaN
    xy = np.full((5, 1, 2), np.nan)
    xy[2:] = 1.0
    present = np.arange(5)[:, None] >= 2
    a = AgentStates(["a"], ["vehicle"], xy, np.zeros((5, 1)), np.zeros((5, 1, 2)), [4.0], [2.0], present)
    assert np.isfinite(a.center_xy).all()


def test_speed_is_rear_axle_speed():
    # turning on the spot about the rear axle: the centre moves, the rear axle does not
    n, w, r = 5, 0.5, 1.5
    h = w * times(n)
    center = r * np.stack([np.cos(h), np.sin(h)], -1)
    vel = r * w * np.stack([-np.sin(h), np.cos(h)], -1)
    ego = EgoStates.from_center(times(n), center, h, vel, np.zeros((n, 2)), np.full(n, w), rear_axle_to_center=r)
    np.testing.assert_allclose(ego.speed, 0.0, atol=1e-12)


# ---------------------------------------------------------------- drivable area


@pytest.mark.parametrize("outside, expected", [(0.29, 1.0), (0.31, 0.0)])
def test_drivable_area_threshold(outside, expected):
    y = -1.75 - outside + EGO_W / 2  # right corners `outside` m beyond the lane edge
    st = episode(ego_const(10, 5.0, y0=y))
    res = drivable_area_compliance(st, road(1))
    assert res.score == expected
    assert not res.details["corners_in_drivable_area"].any()


def test_drivable_polygon_counts_as_drivable():
    shoulder = np.array([[-50.0, -1.75], [350.0, -1.75], [350.0, -4.75], [-50.0, -4.75]])
    st = episode(ego_const(10, 5.0, y0=-1.75 - 1.0 + EGO_W / 2))
    assert drivable_area_compliance(st, road(1)).score == 0.0
    assert drivable_area_compliance(st, road(1, drivable_polygons=(shoulder,))).score == 1.0


def test_drivable_running_value():
    y = np.where(np.arange(20) < 12, 0.0, -3.0)
    res = drivable_area_compliance(episode(ego_from_xy(np.linspace(0, 10, 20), y)), road(1))
    np.testing.assert_array_equal(res.per_frame, (np.arange(20) < 12).astype(float))


# ---------------------------------------------------------------- driving direction


@pytest.mark.parametrize("back, expected", [(1.9, 1.0), (2.1, 0.5), (5.9, 0.5), (6.1, 0.0)])
def test_driving_direction_thresholds(back, expected):
    # devkit window: progress samples i-10 .. i (11 steps at 10 Hz); reverse `back` m over one window
    step = back / 11
    n = 30
    x = 100.0 - step * np.arange(n)
    res = driving_direction_compliance(episode(ego_from_xy(x, np.zeros(n))), road(1))
    assert res.score == expected
    assert np.min(res.details["window_progress"]) == pytest.approx(-back)
    assert np.all(np.diff(res.per_frame) <= 0)


def test_driving_direction_resets_on_lane_change():
    n = 30
    x = 100.0 - 0.25 * np.arange(n)  # 2.75 m backwards per window ...
    y = np.where(np.arange(n) % 8 < 4, 0.0, 3.5)  # ... but the lane changes every 4 frames
    res = driving_direction_compliance(episode(ego_from_xy(x, y)), road(2))
    assert res.score == 1.0


# ---------------------------------------------------------------- speed limit


def test_speed_limit_formula():
    n = 150
    v = np.where((np.arange(n) >= 50) & (np.arange(n) < 100), 17.0, 15.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    ego = ego_from_xy(x, np.zeros(n), vel=np.stack([v, np.zeros(n)], -1), acc=(0.0, 0.0), yaw_rate=0.0)
    res = speed_limit_compliance(episode(ego), road(1, speed_limit=15.0))
    expected = 1 - (50 * 2.0 * 0.1) / (2.23 * 14.9)  # sum(overspeed) dt / (2.23 * duration)
    assert res.score == pytest.approx(expected)
    assert res.per_frame[-1] == res.score and res.per_frame[49] == 1.0
    assert speed_limit_compliance(episode(ego), road(1, speed_limit=None)).score == 1.0


def test_speed_limit_on_connector_uses_max_of_in_and_out():
    lanes = (
        Lane("in", np.array([[-50.0, 0.0], [0.0, 0.0]]), 3.5, speed_limit=10.0, successors=("conn",)),
        Lane("conn", np.array([[0.0, 0.0], [30.0, 0.0]]), 3.5, is_connector=True, successors=("out",)),
        Lane("out", np.array([[30.0, 0.0], [100.0, 0.0]]), 3.5, speed_limit=20.0),
    )
    st = episode(ego_const(10, 18.0, x0=5.0))  # entirely on the connector
    assert speed_limit_compliance(st, LaneMap(lanes)).score == 1.0
    st = episode(ego_const(10, 18.0, x0=-45.0))  # on "in" (limit 10)
    assert speed_limit_compliance(st, LaneMap(lanes)).score < 1.0


# ---------------------------------------------------------------- progress


def _progress(ego_dist, expert_dist, n=20):
    ego = ego_from_xy(np.linspace(10.0, 10.0 + ego_dist, n), np.zeros(n))
    expert = ego_from_xy(np.linspace(10.0, 10.0 + expert_dist, n), np.zeros(n))
    st = episode(ego)
    ep = ego_progress_along_expert_route(st, road(1), ExpertRoute(("lane_0",), expert=expert))
    return ep, ego_is_making_progress(ep)


def test_progress_ratio_rules():
    assert progress_ratio(-2.5, 100.0) == 0.0
    assert progress_ratio(-1.0, 100.0) == pytest.approx(0.02)
    assert progress_ratio(1.5, 1.0) == 1.0  # expert < 2 m
    assert progress_ratio(150.0, 100.0) == 1.0
    ep, emp = _progress(50.0, 100.0)
    assert ep.score == pytest.approx(0.5) and emp.score == 1.0
    assert ep.details["ego_total_m"] == pytest.approx(50.0)
    ep, _ = _progress(-3.0, 100.0)
    assert ep.score == 0.0
    ep, _ = _progress(1.0, 1.5)
    assert ep.score == 1.0


@pytest.mark.parametrize("ego_dist, expected", [(19.0, 0.0), (21.0, 1.0)])
def test_making_progress_threshold(ego_dist, expected):
    _, emp = _progress(ego_dist, 100.0)
    assert emp.score == expected


def test_progress_without_expert_route_is_one():
    st = episode(ego_const(10, 0.0))
    assert ego_progress_along_expert_route(st, road(1), None).score == 1.0
    assert ego_progress_along_expert_route(st, road(1), ExpertRoute()).score == 1.0


def test_progress_across_roadblocks_and_parallel_lanes():
    lanes = (
        Lane("a0", np.array([[0.0, 0.0], [50.0, 0.0]]), 3.5, successors=("b0",), roadblock_id="A", left_id="a1"),
        Lane("a1", np.array([[0.0, 3.5], [50.0, 3.5]]), 3.5, successors=("b1",), roadblock_id="A", right_id="a0"),
        Lane("b0", np.array([[50.0, 0.0], [100.0, 0.0]]), 3.5, roadblock_id="B", left_id="b1"),
        Lane("b1", np.array([[50.0, 3.5], [100.0, 3.5]]), 3.5, roadblock_id="B", right_id="b0"),
    )
    m = LaneMap(lanes)
    n = 21
    ego = ego_from_xy(np.linspace(40.0, 60.0, n), np.full(n, 3.5))  # drives the parallel lane a1 -> b1
    expert = ego_from_xy(np.linspace(40.0, 80.0, n), np.zeros(n))
    route = ExpertRoute(expert_route_lane_ids(m, expert), expert=expert)
    assert route.lane_ids == ("a0", "b0")
    ep = ego_progress_along_expert_route(episode(ego), m, route)
    assert ep.details["ego_total_m"] == pytest.approx(20.0)
    assert ep.details["expert_total_m"] == pytest.approx(40.0)
    assert ep.score == pytest.approx(0.5)


def test_route_context_common_or_connected():
    n = 3
    ctx = route_context(episode(ego_const(n, 5.0, y0=0.0)), road(2))
    assert ctx.in_common_or_connected.all()
    ctx = route_context(episode(ego_const(n, 5.0, y0=1.75)), road(2))
    assert not ctx.in_common_or_connected.any()
    # corners spanning a lane and its successor are connected
    lanes = (Lane("a", np.array([[0.0, 0.0], [50.0, 0.0]]), 3.5, successors=("b",)),
             Lane("b", np.array([[50.0, 0.0], [100.0, 0.0]]), 3.5))
    ctx = route_context(episode(ego_const(n, 0.0, x0=50.0)), LaneMap(lanes))
    assert ctx.in_common_or_connected.all()
