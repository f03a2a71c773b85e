"""Urban streets: waiting_for_pedestrian_to_cross (crosswalk) and traversing_pickup_dropoff (curb lane)."""

from __future__ import annotations

import numpy as np

from ..traffic import CrosswalkGuard, LaneChangeScript, Pedestrian, ScriptedVehicle, SpeedScript
from ._common import Placer, SceneSetup, make_road, rear_from_lane, straight_network

S_EGO = 80.0
ROAD_LEN = 700.0


def waiting_for_pedestrian_to_cross(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(1, 3))
    limit = float(rng.uniform(8.0, 14.0))
    w = float(rng.uniform(3.3, 3.8))
    net = straight_network(n, ROAD_LEN, limit, lane_width=w)
    road = make_road(net, seed)
    ego_lane = int(rng.integers(0, n))
    ego_speed = limit * float(rng.uniform(0.6, 0.95))
    rear, h = rear_from_lane(net, ("a", "b", ego_lane), S_EGO)
    x_c = S_EGO + 2.0 * ego_speed + float(rng.uniform(20.0, 55.0))
    y_lo, y_hi = -w / 2, (n - 0.5) * w
    cw_half = 2.0
    crosswalk = np.array([[x_c - cw_half, y_lo], [x_c + cw_half, y_lo], [x_c + cw_half, y_hi], [x_c - cw_half, y_hi]])
    peds = []
    t_arrive = 2.0 + (x_c - S_EGO - 2.0 * ego_speed) / max(ego_speed, 1.0)  # world time the ego would arrive
    for k in range(int(rng.integers(1, 5))):
        up = bool(rng.random() < 0.6)
        x = x_c + float(rng.uniform(-1.5, 1.5))
        a, b = (y_lo - 2.5, y_hi + 2.5) if up else (y_hi + 2.5, y_lo - 2.5)
        p = Pedestrian(road, [x, a], [x, b], walk_speed=float(rng.uniform(1.0, 1.7)),
                       start_s=max(0.0, t_arrive - float(rng.uniform(-0.5, 3.5)) + 1.2 * k),
                       pause_at=float(rng.uniform(0.2, 0.7)) if rng.random() < 0.3 else 0.0,
                       pause_s=float(rng.uniform(1.0, 3.0)), agent_id=f"ped{k + 1}")
        road.vehicles.append(p)
        peds.append(p)
    late = rng.random() < 0.45
    if late:  # a pedestrian who runs onto the crosswalk when the ego is only 1.5-3 s away from it
        up = bool(rng.random() < 0.5)
        x = x_c + float(rng.uniform(-1.2, 1.2))
        a, b = (y_lo - 1.5, y_hi + 2.5) if up else (y_hi + 1.5, y_lo - 2.5)
        p = Pedestrian(road, [x, a], [x, b], walk_speed=float(rng.uniform(1.8, 2.8)),
                       start_s=max(0.0, t_arrive - float(rng.uniform(1.5, 3.0))), agent_id=f"ped{len(peds) + 1}")
        road.vehicles.append(p)
        peds.append(p)
    place = Placer(road, rng)
    lanes = [("a", "b", i) for i in range(n)]
    guard = CrosswalkGuard(road, lanes, [x_c - cw_half - 2.0] * n, peds, [x_c, 0.5 * (y_lo + y_hi)],
                           0.5 * (y_hi - y_lo), [0.0, 1.0])
    if rng.random() < 0.6:
        place.vehicle(("a", "b", ego_lane), S_EGO + float(rng.uniform(20.0, 35.0)), ego_speed, lane_change=False)
    place.fill(("a", "b", ego_lane), S_EGO - 70, S_EGO - 20, ego_speed, 1.8, lane_change=False)
    for lane in range(n):
        if lane != ego_lane:
            place.fill(("a", "b", lane), S_EGO - 50 + float(rng.uniform(0, 10)), x_c + 60, limit * 0.8, 2.0,
                       keep_clear=((x_c - 8, x_c + 3),), lane_change=False)
    return SceneSetup("waiting_for_pedestrian_to_cross", road, rear, h, ego_speed, [("a", "b", ego_lane)],
                      controllers=[guard], crosswalks=[crosswalk],
                      params={"lanes": n, "limit": limit, "crosswalk_x": x_c, "pedestrians": len(peds),
                              "late_pedestrian": bool(late)})


def traversing_pickup_dropoff(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(1, 3))
    limit = float(rng.uniform(8.0, 14.0))
    net = straight_network(n, ROAD_LEN, limit, lane_width=float(rng.uniform(3.3, 3.7)), curb=True,
                           curb_width=float(rng.uniform(2.6, 3.0)), curb_speed=5.0)
    road = make_road(net, seed)
    ego_lane = 1
    ego_speed = limit * float(rng.uniform(0.6, 0.9))
    rear, h = rear_from_lane(net, ("a", "b", ego_lane), S_EGO)
    place = Placer(road, rng)
    curb = ("a", "b", 0)
    scripts = []
    s = S_EGO - 30.0
    free_spots = []
    while s < S_EGO + 220.0:
        if rng.random() < 0.6:
            place.parked(curb, s, lateral=float(rng.uniform(-0.3, 0.1)))
        else:
            free_spots.append(s)
        s += float(rng.uniform(6.5, 11.0))
    # pull-out: a car leaves the curb into the ego's lane ahead of the ego
    ahead = [f for f in free_spots if S_EGO + 2.0 * ego_speed + 8.0 < f < S_EGO + 2.0 * ego_speed + 45.0]
    if ahead and rng.random() < 0.8:
        s_out = float(ahead[int(rng.integers(0, len(ahead)))])
        free_spots.remove(s_out)
        v = place.vehicle(curb, s_out, 0.0, target_speed=0.0, lane_change=False, cls=ScriptedVehicle, length=4.6)
        t0 = float(rng.uniform(1.5, 4.5))
        go = limit * float(rng.uniform(0.5, 0.8))
        scripts += [SpeedScript(v, t0, go), LaneChangeScript(v, t0 + 0.3, ("a", "b", 1), go)]
    # pull-in: a car ahead of the ego in its lane pulls into a free spot
    for _ in range(int(rng.integers(1, 3))):
        s_in = S_EGO + float(rng.uniform(20.0, 70.0))
        v = place.vehicle(("a", "b", 1), s_in, ego_speed * float(rng.uniform(0.6, 1.0)), lane_change=False,
                          cls=ScriptedVehicle)
        scripts.append(LaneChangeScript(v, float(rng.uniform(2.0, 8.0)), curb, 0.0))
    place.fill(("a", "b", 1), S_EGO - 70, S_EGO - 20, ego_speed, 1.8, lane_change=False)
    if n > 1:
        place.fill(("a", "b", 2), S_EGO - 50, S_EGO + 200, limit * 0.8, float(rng.uniform(1.5, 3.0)),
                   lane_change=False)
    return SceneSetup("traversing_pickup_dropoff", road, rear, h, ego_speed, [("a", "b", ego_lane)],
                      controllers=scripts, params={"lanes": n, "limit": limit, "free_spots": len(free_spots)})


GENERATORS = {
    "waiting_for_pedestrian_to_cross": waiting_for_pedestrian_to_cross,
    "traversing_pickup_dropoff": traversing_pickup_dropoff,
}
