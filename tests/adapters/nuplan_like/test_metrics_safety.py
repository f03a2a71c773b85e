"""no_ego_at_fault_collisions and time_to_collision_within_bound on hand-built encounters."""

import numpy as np
import pytest
from test_metrics_helpers import EGO_L, episode, ego_const, road, track

from asscg.adapters.nuplan_like.metrics import (
    boxes_overlap, find_collisions, no_ego_at_fault_collisions, segment_intersects_box, time_to_collision,
    time_to_collision_within_bound,
)
from asscg.adapters.nuplan_like.metrics.geometry import oriented_boxes_overlap
from asscg.adapters.nuplan_like.world.states import box_corners

N = 30


def _only(collisions):
    assert len(collisions) == 1, collisions
    return collisions[0]


# ---------------------------------------------------------------- geometry


def test_sat_matches_hand_cases():
    a = box_corners(np.zeros(2), 0.0, 4.0, 2.0)
    assert boxes_overlap(a, box_corners(np.array([3.9, 0.0]), 0.0, 4.0, 2.0))
    assert boxes_overlap(a, box_corners(np.array([4.0, 0.0]), 0.0, 4.0, 2.0))  # touching counts (shapely)
    assert not boxes_overlap(a, box_corners(np.array([4.01, 0.0]), 0.0, 4.0, 2.0))
    # rotated 45 deg: the corner reaches 2 + sqrt(2) along x
    assert boxes_overlap(a, box_corners(np.array([3.4, 0.0]), np.pi / 4, 2.0, 2.0))
    assert not boxes_overlap(a, box_corners(np.array([3.45, 0.0]), np.pi / 4, 2.0, 2.0))
    rng = np.random.default_rng(0)
    c = rng.uniform(-4, 4, (500, 2))
    h = rng.uniform(-np.pi, np.pi, 500)
    by_corners = boxes_overlap(a[None], box_corners(c, h, 3.0, 1.0))
    by_params = oriented_boxes_overlap(np.zeros(2), 0.0, 4.0, 2.0, c, h, 3.0, 1.0)
    np.testing.assert_array_equal(by_corners, by_params)
    p, q = np.array([2.0, -1.0]), np.array([2.0, 1.0])
    assert segment_intersects_box(p, q, box_corners(np.array([2.5, 0.0]), 0.0, 1.0, 1.0))
    assert not segment_intersects_box(p, q, box_corners(np.array([2.6, 0.0]), 0.0, 1.0, 1.0))


# ---------------------------------------------------------------- collisions


def test_rear_end_by_follower_is_not_at_fault():
    ego = ego_const(N, 5.0, x0=20.0)
    follower = track(N, 20.0 - 8.0, 0.0, vx=10.0)  # closes at 5 m/s, contact at t = 0.7 s
    st = episode(ego, [follower])
    c = _only(find_collisions(st, road()))
    assert (c.frame, c.collision_type, c.at_fault) == (7, "active_rear_collision", False)
    assert no_ego_at_fault_collisions(st, road()).score == 1.0
    # the follower is behind: ignored by TTC
    assert np.isinf(time_to_collision(st, road())).all()


def test_front_collision_is_at_fault_and_zeroes_ttc():
    ego = ego_const(N, 10.0, x0=0.0)
    lead = track(N, 12.0, 0.0, vx=3.0)
    st = episode(ego, [lead])
    c = _only(find_collisions(st, road()))
    assert c.collision_type == "active_front_collision" and c.at_fault
    res = no_ego_at_fault_collisions(st, road())
    assert res.score == 0.0
    assert res.per_frame[c.frame - 1] == 1.0 and res.per_frame[c.frame] == 0.0
    ttc = time_to_collision(st, road())
    assert ttc[c.frame] == 0.0
    assert np.isinf(ttc[c.frame + 1:]).all()  # the collided track is excluded afterwards


def test_lateral_collision_mid_lane_change_is_at_fault():
    ego = ego_const(N, 10.0, x0=0.0, y0=1.75)  # corners straddle lane_0 / lane_1
    present = np.arange(N) >= 5
    side = track(N, 0.0, 3.5, vx=10.0, present=present)  # alongside in lane_1, appears at frame 5
    st = episode(ego, [side])
    c = _only(find_collisions(st, road()))
    assert (c.frame, c.collision_type, c.at_fault) == (5, "active_lateral_collision", True)
    assert no_ego_at_fault_collisions(st, road()).score == 0.0


def test_lateral_collision_in_lane_is_not_at_fault():
    ego = ego_const(N, 10.0, x0=0.0, y0=0.0)  # fully in lane_0
    side = track(N, 0.0, 1.9, vx=10.0, present=np.arange(N) >= 5)  # the other car drifts over the line
    st = episode(ego, [side])
    c = _only(find_collisions(st, road()))
    assert (c.collision_type, c.at_fault) == ("active_lateral_collision", False)
    assert no_ego_at_fault_collisions(st, road()).score == 1.0


def test_stopped_ego_collision_is_not_at_fault():
    ego = ego_const(N, 0.0, x0=20.0)
    oncoming = track(N, 40.0, 0.0, vx=-8.0)
    st = episode(ego, [oncoming])
    c = _only(find_collisions(st, road()))
    assert (c.collision_type, c.at_fault) == ("stopped_ego_collision", False)
    assert no_ego_at_fault_collisions(st, road()).score == 1.0
    assert np.isinf(time_to_collision(st, road())).all()  # stationary ego: TTC inf


def test_stopped_ego_threshold_is_inclusive():
    for v, expected in ((0.05, "stopped_ego_collision"), (0.06, "stopped_track_collision")):
        st = episode(ego_const(3, v, x0=0.0), [track(3, EGO_L / 2 + 0.5, 0.0, kind="static", length=1.0)])
        assert _only(find_collisions(st, road())).collision_type == expected


def test_static_objects_half_then_zero_and_counted_once():
    ego = ego_const(N, 5.0, x0=0.0)
    cone = track(N, 6.0, 0.0, kind="static", length=0.5, width=0.5)
    one = episode(ego, [cone])
    c = _only(find_collisions(one, road()))
    assert c.collision_type == "stopped_track_collision" and c.at_fault
    assert no_ego_at_fault_collisions(one, road()).score == 0.5  # the cone overlaps many frames: counted once
    two = episode(ego, [cone, track(N, 9.0, 0.5, kind="static", length=0.5, width=0.5)])
    res = no_ego_at_fault_collisions(two, road())
    assert res.score == 0.0
    assert list(np.unique(res.per_frame)) == [0.0, 0.5, 1.0]


def test_pedestrian_collision_is_zero():
    ego = ego_const(N, 8.0, x0=0.0)
    ped = track(N, 12.0, -3.0, vy=1.5, kind="pedestrian", length=0.6, width=0.6)  # crossing in front
    st = episode(ego, [ped])
    c = _only(find_collisions(st, road()))
    assert c.kind == "pedestrian" and c.at_fault
    assert no_ego_at_fault_collisions(st, road()).score == 0.0


def test_no_tracks_scores_one():
    st = episode(ego_const(N, 5.0))
    assert no_ego_at_fault_collisions(st, road()).score == 1.0
    assert time_to_collision_within_bound(st, road()).score == 1.0


# ---------------------------------------------------------------- TTC


@pytest.mark.parametrize("gap, expected, passes", [(4.45, 0.9, False), (5.95, 1.2, True)])
def test_ttc_to_a_lead(gap, expected, passes):
    # ego at 10 m/s, lead at 5 m/s: the bumper gap closes 0.5 m per 0.1 s step
    lead_x = EGO_L / 2 + gap + 4.5 / 2
    st = episode(ego_const(1, 10.0), [track(1, lead_x, 0.0, vx=5.0)])
    ttc = time_to_collision(st, road())
    assert ttc[0] == pytest.approx(expected)
    assert time_to_collision_within_bound(st, road()).score == float(passes)


def test_ttc_ignores_a_track_behind_and_lateral_tracks_in_lane():
    behind = track(3, -8.0, 0.0, vx=20.0)  # would hit the ego's rear within 0.5 s
    assert np.isinf(time_to_collision(episode(ego_const(3, 10.0), [behind]), road())).all()
    # a car beside (angle 90 deg) closing laterally: ignored while the ego is in its lane ...
    beside = track(3, 0.0, 3.5, vx=10.0, vy=-2.0, heading=0.0)
    assert np.isinf(time_to_collision(episode(ego_const(3, 10.0, y0=0.0), [beside]), road())).all()
    # ... but counted when the ego straddles two lanes (mid lane change)
    beside = track(3, 0.0, 4.5, vx=10.0, vy=-2.0, heading=-np.pi / 2)
    ttc = time_to_collision(episode(ego_const(3, 10.0, y0=1.75), [beside]), road())
    assert np.isfinite(ttc[0])


def test_ttc_running_value_is_cumulative():
    st = episode(ego_const(20, 10.0), [track(20, 14.0, 0.0, vx=5.0)])
    res = time_to_collision_within_bound(st, road())
    assert np.all(np.diff(res.per_frame) <= 0)
    assert res.per_frame[-1] == res.score == 0.0
    first_fail = int(np.argmax(res.details["ttc"] <= 0.95))
    assert res.per_frame[first_fail - 1] == 1.0 and res.per_frame[first_fail] == 0.0
