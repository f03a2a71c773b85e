"""Multi-lane road scenes: following, lane changes, long vehicles, speeds, density, queues, braking leads.

Every generator takes ``(rng, seed)`` and returns a :class:`SceneSetup`. The ego starts the 2 s warm-up at
``S_EGO`` on its lane; the scored episode begins 2 s later.
"""

from __future__ import annotations

import numpy as np

from ..traffic import IDMParams, LaneChangeScript, ScriptedVehicle, SpeedScript
from ._common import Placer, SceneSetup, make_road, rear_from_lane, straight_network

S_EGO = 120.0
ROAD_LEN = 1100.0


def _base(rng, seed, n_lanes, limit, ego_lane, ego_speed):
    net = straight_network(n_lanes, ROAD_LEN, limit, lane_width=float(rng.uniform(3.4, 3.9)))
    road = make_road(net, seed)
    rear, h = rear_from_lane(net, ("a", "b", ego_lane), S_EGO)
    return net, road, rear, h


def _fill_others(place: Placer, n_lanes, ego_lane, limit, rng, headway, skip=(), speed_frac=(0.75, 0.95),
                 s_from=S_EGO - 90, s_to=S_EGO + 260, clear=10.0):
    for lane in range(n_lanes):
        if lane in skip:
            continue
        spd = limit * float(rng.uniform(*speed_frac))
        keep = ((S_EGO - clear, S_EGO + clear),) if lane == ego_lane else ()
        place.fill(("a", "b", lane), s_from + float(rng.uniform(0, 15)), s_to, spd, headway, keep_clear=keep)


def _neighbour_lane(rng, n: int, ego_lane: int) -> int:
    if ego_lane == 0:
        return 1
    if ego_lane == n - 1:
        return n - 2
    return ego_lane + (1 if rng.random() < 0.5 else -1)


def _cut_in(place: Placer, rng, n: int, ego_lane: int, speed: float, ahead=(6.5, 12.0), at_s=(2.5, 6.0),
            merge_speed: float | None = None) -> list:
    """An aggressive driver in a neighbour lane, just ahead of the ego (``ahead`` = centre distance [m] at the
    start of the warm-up, never less than two half lengths plus a metre, so it never side-swipes the ego), that
    cuts into the ego's lane at world time ``at_s`` [s] and then settles at ``merge_speed`` [m/s]: the ego must
    open the gap itself (hard braking, short time to collision), which no planner forecasting at constant
    velocity sees coming."""
    if n < 2 or ahead[1] < 6.5:
        return []
    ahead = (max(ahead[0], 6.5), ahead[1])
    other = _neighbour_lane(rng, n, ego_lane)
    s_cut = S_EGO + float(rng.uniform(*ahead))
    lane = place.road.network.get_lane(("a", "b", other))
    # make room in the neighbour lane (traffic there was placed first)
    place.road.vehicles[:] = [v for v in place.road.vehicles if getattr(v, "lane_index", None) != ("a", "b", other)
                              or abs(lane.local_coordinates(v.position)[0] - s_cut) > 9.0]
    cut = place.vehicle(("a", "b", other), s_cut, speed * float(rng.uniform(1.0, 1.15)), lane_change=False,
                        cls=ScriptedVehicle, aggressive=1.0)
    merge = speed * float(rng.uniform(0.6, 0.95)) if merge_speed is None else merge_speed
    return [LaneChangeScript(cut, float(rng.uniform(*at_s)), ("a", "b", ego_lane), merge)]


def _hard_brake_params(rng, decel=(3.0, 6.0)) -> IDMParams:
    """IDM parameters of a driver who brakes at ``decel`` [m/s^2] when its script asks it to slow down."""
    b = float(rng.uniform(*decel))
    return IDMParams(acc_max=float(rng.uniform(1.2, 2.0)), decel=b, hard_acc=max(6.0, b + 0.5))


def _slow_down(vehicle, rng, at_s=(3.0, 9.0), to=(0.0, 0.6), restart_p: float = 0.5) -> list:
    """Scripts that make ``vehicle`` slow to ``to`` x its speed at ``at_s`` [s], and maybe speed up again later
    (stop-and-go)."""
    t = float(rng.uniform(*at_s))
    v0 = float(vehicle.target_speed)
    scripts = [SpeedScript(vehicle, t, v0 * float(rng.uniform(*to)))]
    if rng.random() < restart_p:
        scripts.append(SpeedScript(vehicle, t + float(rng.uniform(3.0, 6.0)), v0 * float(rng.uniform(0.6, 1.0))))
    return scripts


def following_lane_with_lead(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(2, 5))
    limit = float(rng.uniform(13.0, 25.0))
    ego_lane = int(rng.integers(0, n))
    ego_speed = limit * float(rng.uniform(0.7, 0.95))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    gap = float(rng.uniform(18.0, 45.0))
    lead_speed = ego_speed * float(rng.uniform(0.5, 0.95))
    lead = place.vehicle(("a", "b", ego_lane), S_EGO + gap, lead_speed, lane_change=False, cls=ScriptedVehicle,
                         params=_hard_brake_params(rng, (2.5, 5.5)))
    place.fill(("a", "b", ego_lane), S_EGO + gap + 25, S_EGO + 260, lead_speed, 1.6)
    place.fill(("a", "b", ego_lane), S_EGO - 80, S_EGO - 20, ego_speed, 1.8)
    _fill_others(place, n, ego_lane, limit, rng, float(rng.uniform(1.5, 3.5)), skip=(ego_lane,))
    scripts = []
    if rng.random() < 0.7:  # an aggressive driver cuts in between the ego and its lead
        scripts += _cut_in(place, rng, n, ego_lane, ego_speed, ahead=(6.5, min(12.0, gap - 6.0)), at_s=(2.2, 4.5),
                           merge_speed=lead_speed * float(rng.uniform(0.7, 1.0)))
    brakes = rng.random() < 0.5  # the lead slows down sharply (and maybe goes again): stop-and-go
    if brakes:
        scripts += _slow_down(lead, rng, at_s=(3.0, 10.0), to=(0.1, 0.5))
    return SceneSetup("following_lane_with_lead", road, rear, h, ego_speed, [("a", "b", ego_lane)],
                      controllers=scripts, params={"lanes": n, "limit": limit, "gap": gap, "lead_speed": lead_speed,
                                                   "cut_in": any(isinstance(c, LaneChangeScript) for c in scripts),
                                                   "lead_brakes": bool(brakes)})


def changing_lane(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(2, 5))
    limit = float(rng.uniform(13.0, 25.0))
    ego_lane = int(rng.integers(0, n))
    if ego_lane == 0:
        target = 1
    elif ego_lane == n - 1:
        target = n - 2
    else:
        target = ego_lane + (1 if rng.random() < 0.5 else -1)
    ego_speed = limit * float(rng.uniform(0.65, 0.9))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    headway = float(rng.uniform(0.5, 1.6))
    tgt_speed = ego_speed * float(rng.uniform(0.85, 1.15))
    place.fill(("a", "b", target), S_EGO - 70 + float(rng.uniform(0, 20)), S_EGO + 220, tgt_speed, headway)
    # a slower vehicle ahead in the ego's lane motivates the change
    place.vehicle(("a", "b", ego_lane), S_EGO + float(rng.uniform(30, 70)), ego_speed * float(rng.uniform(0.4, 0.8)),
                  lane_change=False)
    place.fill(("a", "b", ego_lane), S_EGO - 80, S_EGO - 25, ego_speed, 2.0)
    _fill_others(place, n, ego_lane, limit, rng, float(rng.uniform(1.5, 3.5)), skip=(ego_lane, target))
    return SceneSetup("changing_lane", road, rear, h, ego_speed, [("a", "b", target)],
                      warmup_speed=ego_speed,
                      params={"lanes": n, "limit": limit, "from": ego_lane, "to": target, "headway": headway})


def behind_long_vehicle(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(2, 4))
    limit = float(rng.uniform(12.0, 22.0))
    ego_lane = int(rng.integers(0, n))
    ego_speed = limit * float(rng.uniform(0.6, 0.9))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    length = float(rng.uniform(11.0, 18.0))
    gap = float(rng.uniform(14.0, 35.0)) + length / 2
    truck_speed = ego_speed * float(rng.uniform(0.35, 0.85))
    slow_p = IDMParams(acc_max=float(rng.uniform(0.6, 1.2)), decel=2.0, jam_gap=4.0, time_gap=1.8)
    truck = place.vehicle(("a", "b", ego_lane), S_EGO + gap, truck_speed, length=length,
                          width=float(rng.uniform(2.4, 2.6)), params=slow_p, lane_change=False, cls=ScriptedVehicle)
    scripts = []
    if rng.random() < 0.5:  # the truck brakes for something the ego cannot see past it
        truck.set_params(IDMParams(acc_max=slow_p.acc_max, decel=float(rng.uniform(2.5, 4.5)), jam_gap=4.0,
                                   time_gap=1.8))
        scripts = _slow_down(truck, rng, at_s=(3.0, 9.0), to=(0.0, 0.4))
    if rng.random() < 0.5:  # a second long vehicle in the next lane
        other = ego_lane + 1 if ego_lane + 1 < n else ego_lane - 1
        place.vehicle(("a", "b", other), S_EGO + float(rng.uniform(-10, 40)), limit * float(rng.uniform(0.5, 0.8)),
                      length=float(rng.uniform(10, 16)), width=2.5, params=slow_p, lane_change=False)
        skip = (ego_lane, other)
    else:
        skip = (ego_lane,)
    place.fill(("a", "b", ego_lane), S_EGO - 80, S_EGO - 20, ego_speed, 1.8)
    _fill_others(place, n, ego_lane, limit, rng, float(rng.uniform(1.8, 3.5)), skip=skip)
    return SceneSetup("behind_long_vehicle", road, rear, h, ego_speed, [("a", "b", ego_lane)], controllers=scripts,
                      params={"lanes": n, "limit": limit, "truck_length": length, "truck_speed": truck_speed,
                              "truck_brakes": bool(scripts)})


def high_magnitude_speed(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(3, 5))
    limit = float(rng.uniform(26.0, 33.0))
    ego_lane = int(rng.integers(0, n))
    ego_speed = limit * float(rng.uniform(0.85, 1.0))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    scripts = []
    if rng.random() < 0.75:
        lead = place.vehicle(("a", "b", ego_lane), S_EGO + float(rng.uniform(45, 120)),
                             limit * float(rng.uniform(0.7, 0.9)), lane_change=False, cls=ScriptedVehicle,
                             params=_hard_brake_params(rng, (3.0, 5.5)))
        if rng.random() < 0.6:  # a traffic wave: the lead brakes hard from highway speed
            scripts = _slow_down(lead, rng, at_s=(2.5, 8.0), to=(0.2, 0.55), restart_p=0.6)
    _fill_others(place, n, ego_lane, limit, rng, float(rng.uniform(1.6, 3.5)), skip=(ego_lane,),
                 speed_frac=(0.8, 1.0), s_to=S_EGO + 400)
    place.fill(("a", "b", ego_lane), S_EGO - 90, S_EGO - 35, ego_speed, 2.0)
    return SceneSetup("high_magnitude_speed", road, rear, h, ego_speed, [("a", "b", ego_lane)], controllers=scripts,
                      params={"lanes": n, "limit": limit, "wave": bool(scripts)})


def low_magnitude_speed(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(1, 4))
    limit = float(rng.uniform(11.0, 20.0))
    ego_lane = int(rng.integers(0, n))
    jam = float(rng.uniform(1.5, 5.0))
    ego_speed = jam * float(rng.uniform(0.8, 1.2))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    lead_gap = float(rng.uniform(9.0, 16.0))
    lead = place.vehicle(("a", "b", ego_lane), S_EGO + lead_gap, jam, target_speed=jam, lane_change=False,
                         cls=ScriptedVehicle)
    scripts = [SpeedScript(lead, float(rng.uniform(4.0, 14.0)), jam * float(rng.uniform(0.3, 2.0)))]
    place.fill(("a", "b", ego_lane), S_EGO + lead_gap + 8, S_EGO + 150, jam, 1.0, target_speed=jam,
               lane_change=False)
    for lane in range(n):
        if lane != ego_lane:
            spd = jam * float(rng.uniform(0.7, 1.6))
            place.fill(("a", "b", lane), S_EGO - 40, S_EGO + 150, spd, 1.0, target_speed=spd, lane_change=False)
    cut = rng.random() < 0.6  # a neighbour squeezes into the gap in front of the ego
    if cut:
        scripts += _cut_in(place, rng, n, ego_lane, max(jam, 1.5), ahead=(6.5, lead_gap + 6.0), at_s=(2.0, 7.0),
                           merge_speed=jam * float(rng.uniform(0.3, 1.0)))
    return SceneSetup("low_magnitude_speed", road, rear, h, ego_speed, [("a", "b", ego_lane)], controllers=scripts,
                      warmup_speed=jam, params={"lanes": n, "limit": limit, "jam_speed": jam,
                                                "cut_in": bool(cut and n > 1)})


def near_multiple_vehicles(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(3, 5))
    limit = float(rng.uniform(12.0, 22.0))
    ego_lane = int(rng.integers(0, n))
    speed = limit * float(rng.uniform(0.45, 0.8))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, speed)
    place = Placer(road, rng)
    headway = float(rng.uniform(0.6, 1.3))
    for lane in range(n):
        spd = speed * float(rng.uniform(0.85, 1.15))
        keep = ((S_EGO - 9, S_EGO + 9),) if lane == ego_lane else ()
        place.fill(("a", "b", lane), S_EGO - 70 + float(rng.uniform(0, 10)), S_EGO + 200, spd, headway,
                   keep_clear=keep, aggressive=float(rng.uniform(0, 1)))
    scripts = (_cut_in(place, rng, n, ego_lane, speed, merge_speed=speed * float(rng.uniform(0.75, 1.0)))
               if rng.random() < 0.6 else [])
    return SceneSetup("near_multiple_vehicles", road, rear, h, speed, [("a", "b", ego_lane)], controllers=scripts,
                      params={"lanes": n, "limit": limit, "speed": speed, "headway": headway,
                              "cut_in": bool(scripts)})


def stationary_in_traffic(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(1, 4))
    limit = float(rng.uniform(11.0, 18.0))
    ego_lane = int(rng.integers(0, n))
    ego_speed = float(rng.uniform(0.0, 2.0))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    gap0 = float(rng.uniform(8.0, 14.0))
    queue = []
    s = S_EGO + gap0
    for _ in range(int(rng.integers(3, 8))):
        queue.append(place.vehicle(("a", "b", ego_lane), s, 0.0, target_speed=0.0, lane_change=False,
                                   cls=ScriptedVehicle))
        s += float(rng.uniform(7.0, 9.5))
    release = float(rng.uniform(5.0, 16.0))
    go_speed = limit * float(rng.uniform(0.3, 0.7))
    scripts = [SpeedScript(v, release + 0.8 * k, go_speed) for k, v in enumerate(reversed(queue))]
    for lane in range(n):
        if lane != ego_lane:
            moving = rng.random() < 0.4
            spd = float(rng.uniform(2.0, 6.0)) if moving else 0.0
            place.fill(("a", "b", lane), S_EGO - 30, S_EGO + 80, spd, 0.6, target_speed=spd, lane_change=False,
                       cls=ScriptedVehicle)
    return SceneSetup("stationary_in_traffic", road, rear, h, ego_speed, [("a", "b", ego_lane)], controllers=scripts,
                      warmup_speed=ego_speed, params={"lanes": n, "limit": limit, "release_s": release})


def stopping_with_lead(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(1, 4))
    limit = float(rng.uniform(11.0, 22.0))
    ego_lane = int(rng.integers(0, n))
    ego_speed = limit * float(rng.uniform(0.6, 0.9))
    net, road, rear, h = _base(rng, seed, n, limit, ego_lane, ego_speed)
    place = Placer(road, rng)
    gap = 5.0 + ego_speed * float(rng.uniform(0.5, 1.6))  # a short time headway when the lead brakes
    decel = float(rng.uniform(2.5, 6.5))  # up to an emergency stop
    lead = place.vehicle(("a", "b", ego_lane), S_EGO + gap, ego_speed, lane_change=False, cls=ScriptedVehicle,
                         params=IDMParams(acc_max=min(decel, 2.5), decel=decel, hard_acc=max(6.0, decel + 0.5)))
    t_brake = float(rng.uniform(2.0, 6.0))
    scripts = [SpeedScript(lead, t_brake, 0.0)]
    if rng.random() < 0.5:
        scripts.append(SpeedScript(lead, t_brake + float(rng.uniform(5.0, 9.0)), ego_speed * 0.6))
    place.fill(("a", "b", ego_lane), S_EGO - 80, S_EGO - 20, ego_speed, 1.8)
    _fill_others(place, n, ego_lane, limit, rng, float(rng.uniform(1.8, 3.5)), skip=(ego_lane,))
    return SceneSetup("stopping_with_lead", road, rear, h, ego_speed, [("a", "b", ego_lane)], controllers=scripts,
                      params={"lanes": n, "limit": limit, "gap": gap, "lead_decel": decel, "t_brake": t_brake})


GENERATORS = {
    "behind_long_vehicle": behind_long_vehicle,
    "changing_lane": changing_lane,
    "following_lane_with_lead": following_lane_with_lead,
    "high_magnitude_speed": high_magnitude_speed,
    "low_magnitude_speed": low_magnitude_speed,
    "near_multiple_vehicles": near_multiple_vehicles,
    "stationary_in_traffic": stationary_in_traffic,
    "stopping_with_lead": stopping_with_lead,
}
