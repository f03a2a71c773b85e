"""Four-arm junctions: starting_left_turn, starting_right_turn (priority rules) and
starting_straight_traffic_light_intersection_traversal (signalised)."""

from __future__ import annotations

import numpy as np

from ..traffic import LightController, TrafficLight, YieldRegulator
from ._common import Junction, Placer, SceneSetup, junction_network, make_road, rear_from_lane

ACCESS = 230.0
EGO_ARM = 3  # the ego approaches from the south, heading north


def _traffic(place: Placer, j: Junction, rng, limit: float, per_arm: tuple, ego_arm: int, turn_p=(0.25, 0.5, 0.25),
             lights: bool = False):
    for k in range(4):
        lo, hi = per_arm
        count = int(rng.integers(lo, hi + 1))
        dist = float(rng.uniform(4.0, 22.0))
        for _ in range(count):
            turn = ["left", "straight", "right"][int(rng.choice(3, p=turn_p))]
            route = j.route(k, turn)
            approach = place.road.network.get_lane(route[0])
            s = approach.length - dist
            if k == ego_arm:
                dist += float(rng.uniform(12.0, 25.0))
                continue
            if s < 5:
                break
            spd = limit * float(rng.uniform(0.6, 0.95))
            if lights:
                spd *= float(rng.uniform(0.5, 1.0))
            place.vehicle(route[0], s, spd, target_speed=limit * float(rng.uniform(0.8, 1.0)), route=list(route[1:]),
                          lane_change=False)
            dist += 8.0 + spd * float(rng.uniform(1.2, 2.5))


def _exit_traffic(place: Placer, j: Junction, rng, limit: float):
    for k in range(4):
        if rng.random() < 0.5:
            idx = (f"exit{k}", f"out{k}", 0)
            spd = limit * float(rng.uniform(0.7, 0.95))
            place.vehicle(idx, float(rng.uniform(25.0, 70.0)), spd, lane_change=False)


def _turn_scene(kind: str, turn: str, rng: np.random.Generator, seed: int) -> SceneSetup:
    limit = float(rng.uniform(9.0, 14.0))
    ego_major = bool(rng.random() < 0.25)
    major = (1, 3) if ego_major else (0, 2)
    j = junction_network(limit, access=ACCESS, lane_width=float(rng.uniform(3.4, 3.9)),
                         corner_radius=float(rng.uniform(5.0, 9.0)), major_arms=major)
    road = make_road(j.net, seed)
    place = Placer(road, rng)
    route = j.route(EGO_ARM, turn)
    ego_speed = float(rng.uniform(0.0, 4.0))
    dist0 = float(rng.uniform(4.0, 14.0)) + 2.0 * ego_speed  # to the stop line at warm-up start
    approach = j.net.get_lane(route[0])
    rear, h = rear_from_lane(j.net, route[0], approach.length - dist0)
    density = (int(rng.integers(1, 3)), int(rng.integers(2, 5)))
    _traffic(place, j, rng, limit, density, EGO_ARM)
    _exit_traffic(place, j, rng, limit)
    if rng.random() < 0.5:  # a follower behind the ego
        place.vehicle(route[0], approach.length - dist0 - float(rng.uniform(15.0, 35.0)), ego_speed + 2.0,
                      target_speed=limit * 0.8, route=list(j.route(EGO_ARM, "straight")[1:]), lane_change=False)
    reg = YieldRegulator(road, np.zeros(2), radius=45.0)
    return SceneSetup(kind, road, rear, h, ego_speed, route, controllers=[reg], junction_center=np.zeros(2),
                      junction_radius=j.half_size + 1.0, warmup_speed=max(ego_speed, 1.0) if ego_speed > 0.5 else 0.0,
                      connectors=j.connectors,
                      params={"limit": limit, "ego_major": ego_major, "density": list(density), "turn": turn})


def starting_left_turn(rng: np.random.Generator, seed: int) -> SceneSetup:
    return _turn_scene("starting_left_turn", "left", rng, seed)


def starting_right_turn(rng: np.random.Generator, seed: int) -> SceneSetup:
    return _turn_scene("starting_right_turn", "right", rng, seed)


def starting_straight_traffic_light_intersection_traversal(rng: np.random.Generator, seed: int) -> SceneSetup:
    kind = "starting_straight_traffic_light_intersection_traversal"
    limit = float(rng.uniform(10.0, 15.0))
    j = junction_network(limit, access=ACCESS, lane_width=float(rng.uniform(3.4, 3.9)),
                         corner_radius=float(rng.uniform(5.0, 9.0)), major_arms=(0, 1, 2, 3))
    road = make_road(j.net, seed)
    place = Placer(road, rng)
    g_ns, g_ew, yellow = float(rng.uniform(7.0, 14.0)), float(rng.uniform(7.0, 14.0)), 3.0
    cycle = g_ns + g_ew + 2 * yellow
    # phase of the NS light at frame 0 (world time 2 s): red with 1..8 s to green, or early green
    if rng.random() < 0.65:
        c0 = cycle - float(rng.uniform(1.0, min(8.0, g_ew + yellow)))
    else:
        c0 = float(rng.uniform(0.0, 0.4 * g_ns))
    offset = (c0 - 2.0) % cycle
    ns = TrafficLight("ns", (j.approach(1), j.approach(3)), g_ns, yellow, g_ew + yellow, offset)
    ew = TrafficLight("ew", (j.approach(0), j.approach(2)), g_ew, yellow, g_ns + yellow, offset - (g_ns + yellow))
    lights = [ns, ew]
    stop_lines = [(j.approach(k), j.net.get_lane(j.approach(k)).length - 0.5, "ns" if k % 2 else "ew")
                  for k in range(4)]
    route = j.route(EGO_ARM, "straight")
    ego_speed = float(rng.uniform(0.0, 6.0))
    dist0 = float(rng.uniform(6.0, 20.0)) + 2.0 * ego_speed
    approach = j.net.get_lane(route[0])
    rear, h = rear_from_lane(j.net, route[0], approach.length - dist0)
    if rng.random() < 0.5:  # a lead vehicle queued ahead of the ego
        place.vehicle(route[0], approach.length - max(dist0 - 12.0, 4.0), 0.0, target_speed=limit * 0.9,
                      route=list(j.route(EGO_ARM, ["straight", "right"][int(rng.integers(0, 2))])[1:]),
                      lane_change=False)
    _traffic(place, j, rng, limit, (1, 4), EGO_ARM, turn_p=(0.15, 0.65, 0.2), lights=True)
    _exit_traffic(place, j, rng, limit)
    ctrl = LightController(road, lights)
    reg = YieldRegulator(road, np.zeros(2), radius=40.0)
    return SceneSetup(kind, road, rear, h, ego_speed, route, controllers=[ctrl, reg], lights=lights,
                      stop_lines=stop_lines, junction_center=np.zeros(2), junction_radius=j.half_size + 1.0,
                      warmup_speed=ego_speed, connectors=j.connectors,
                      params={"limit": limit, "green_ns": g_ns, "green_ew": g_ew, "cycle_at_frame0": c0})


GENERATORS = {
    "starting_left_turn": starting_left_turn,
    "starting_right_turn": starting_right_turn,
    "starting_straight_traffic_light_intersection_traversal": starting_straight_traffic_light_intersection_traversal,
}
