"""Curved roads: high_lateral_acceleration (an arc whose speed limit exceeds its comfortable speed)."""

from __future__ import annotations

import numpy as np

from ._common import Placer, SceneSetup, curve_network, make_road, rear_from_lane


def high_lateral_acceleration(rng: np.random.Generator, seed: int) -> SceneSetup:
    n = int(rng.integers(1, 3))
    radius = float(rng.uniform(25.0, 70.0))
    angle = float(np.radians(rng.uniform(60.0, 160.0)))
    left = bool(rng.random() < 0.5)
    lat = float(rng.uniform(3.5, 8.0))  # v_limit^2 / R on lane 0
    limit = float(np.clip(np.sqrt(lat * radius), 9.0, 22.0))
    l_in = 200.0
    net = curve_network(n, radius, angle, limit, lane_width=float(rng.uniform(3.4, 3.8)), l_in=l_in, l_out=300.0,
                        left=left)
    road = make_road(net, seed)
    ego_lane = int(rng.integers(0, n))
    ego_speed = limit * float(rng.uniform(0.8, 1.0))
    s_start = l_in - 2.0 * ego_speed - float(rng.uniform(35.0, 80.0))
    rear, h = rear_from_lane(net, ("a", "b", ego_lane), s_start)
    place = Placer(road, rng)
    route = [("a", "b", ego_lane), ("b", "c", ego_lane), ("c", "d", ego_lane)]
    for lane in range(n):
        lanes = [("a", "b", lane), ("b", "c", lane), ("c", "d", lane)]
        for _ in range(int(rng.integers(0, 3))):
            seg = int(rng.integers(0, 2))
            length = net.get_lane(lanes[seg]).length
            s = float(rng.uniform(0.0, length))
            if seg == 0 and lane == ego_lane and abs(s - s_start) < 25.0:
                continue
            if seg == 0 and lane == ego_lane and s < s_start:
                continue
            spd = limit * float(rng.uniform(0.6, 0.95))
            place.vehicle(lanes[seg], s, spd, route=list(lanes[seg + 1:]), lane_change=False)
    return SceneSetup("high_lateral_acceleration", road, rear, h, ego_speed, route,
                      params={"radius": radius, "angle_deg": float(np.degrees(angle)), "left": left, "limit": limit,
                              "lanes": n})


GENERATORS = {"high_lateral_acceleration": high_lateral_acceleration}
