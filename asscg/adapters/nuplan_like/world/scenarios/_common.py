"""Shared pieces of the scenario generators: the scene description, road builders and vehicle placement.

Coordinates are the usual mathematical frame (x right, y up, headings counter-clockwise), with right-hand
traffic: a lane's lateral coordinate is positive to its left. (highway-env's own envs are drawn with y down, so
their "left" turns are right turns in this frame; we build our own roads and never use its envs.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork

from ..traffic import FastRoad, IDMParams, StaticVehicle, TrafficVehicle

LaneIndex = tuple  # (from_node, to_node, id)
N, C, S = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED


def lane_id(index: LaneIndex) -> str:
    """String id of a highway-env lane index, e.g. ``"a:b:1"``."""
    return f"{index[0]}:{index[1]}:{index[2]}"


@dataclass
class SceneSetup:
    """Everything a generator decides about one scene; the world adds the ego and runs it.

    Attributes:
        scenario_type: the nuPlan type name.
        road: highway-env road with its network and background vehicles (the ego is added by the world).
        ego_rear_xy, ego_heading, ego_speed: the ego's state at the start of the 2 s warm-up.
        route: ordered lane indexes the ego must follow (the mission).
        controllers: objects with ``update(world_time_s)`` run before every sub-step (lights, guards, scripts).
        lights: traffic lights (also inside a ``LightController`` in ``controllers``).
        stop_lines: (lane index, s [m], light id) of signalised stop lines, for the red-light check.
        crosswalks: [4, 2] polygons of crosswalks [m] (observation and rendering).
        junction_center: centre of the junction if any [m] (its area is flagged as intersection in the map).
        junction_radius: radius of that area [m].
        warmup_speed: the warm-up controller's cruise speed [m/s].
        params: the generator's sampled parameters, JSON-serialisable (recorded with the scene).
        connectors: lane indexes that are lane connectors (inside a junction).
    """

    scenario_type: str
    road: Road
    ego_rear_xy: np.ndarray
    ego_heading: float
    ego_speed: float
    route: list
    controllers: list = field(default_factory=list)
    lights: list = field(default_factory=list)
    stop_lines: list = field(default_factory=list)
    crosswalks: list = field(default_factory=list)
    junction_center: np.ndarray | None = None
    junction_radius: float = 0.0
    warmup_speed: float | None = None
    params: dict[str, Any] = field(default_factory=dict)
    connectors: set = field(default_factory=set)


class Placer:
    """Adds background vehicles with unique ids and per-vehicle IDM parameters."""

    def __init__(self, road: Road, rng: np.random.Generator):
        self.road, self.rng = road, rng
        self.count = 0

    def _next_id(self, prefix: str) -> str:
        self.count += 1
        return f"{prefix}{self.count}"

    def vehicle(self, index: LaneIndex, s: float, speed: float, *, target_speed: float | None = None,
                length: float = 0.0, width: float = 0.0, params: IDMParams | None = None, cls=TrafficVehicle,
                lane_change: bool = True, route=None, lateral: float = 0.0, aggressive: float = 0.0):
        lane = self.road.network.get_lane(index)
        length = length or float(self.rng.uniform(4.4, 5.2))
        width = width or float(self.rng.uniform(1.8, 2.1))
        v = cls(self.road, lane.position(s, lateral), lane.heading_at(s), float(speed), target_lane_index=index,
                target_speed=float(target_speed if target_speed is not None else speed), route=route,
                enable_lane_change=lane_change, params=params or IDMParams.sample(self.rng, aggressive),
                length=length, width=width, agent_id=self._next_id("v"))
        self.road.vehicles.append(v)
        return v

    def parked(self, index: LaneIndex, s: float, lateral: float = 0.0, length: float = 0.0):
        lane = self.road.network.get_lane(index)
        length = length or float(self.rng.uniform(4.3, 5.3))
        v = StaticVehicle(self.road, lane.position(s, lateral), lane.heading_at(s), length=length,
                          width=float(self.rng.uniform(1.8, 2.05)), agent_id=self._next_id("p"))
        self.road.vehicles.append(v)
        return v

    def fill(self, index: LaneIndex, s_from: float, s_to: float, speed: float, headway_s: float, *,
             jitter: float = 0.25, keep_clear: tuple = (), **kw) -> list:
        """Vehicles from ``s_from`` to ``s_to`` spaced by ``6 + speed * headway`` (+-jitter), skipping
        ``keep_clear`` = ((s_lo, s_hi), ...) intervals."""
        out, s = [], s_from
        while s < s_to:
            if not any(lo - 6 <= s <= hi + 6 for lo, hi in keep_clear):
                spd = max(0.0, speed * float(self.rng.uniform(0.9, 1.1)))
                out.append(self.vehicle(index, s, spd, **kw))
            gap = 6.5 + speed * headway_s
            s += gap * float(self.rng.uniform(1 - jitter, 1 + jitter))
        return out


def make_road(net: RoadNetwork, seed: int) -> Road:
    """A road whose behaviour RNG (MOBIL timers, route choices) is seeded."""
    return FastRoad(network=net, np_random=np.random.RandomState(seed % (2**32)), record_history=False,
                neighbour_vehicles_connected_lanes=True)


def straight_network(n_lanes: int, length: float, speed_limit: float, lane_width: float = 3.7,
                     curb: bool = False, curb_width: float = 3.0, curb_speed: float | None = None,
                     nodes=("a", "b"), split_at: float | None = None) -> RoadNetwork:
    """Parallel straight lanes heading +x. Lane 0 is the right-most (curb lane when ``curb``); ids increase
    to the left. With ``split_at`` the road has two segments a->b and b->c (successors in the map)."""
    net = RoadNetwork()
    ys, widths, limits = [], [], []
    y = 0.0
    total = n_lanes + (1 if curb else 0)
    for i in range(total):
        w = curb_width if (curb and i == 0) else lane_width
        if i > 0:
            y += 0.5 * (widths[-1] + w)
        ys.append(y)
        widths.append(w)
        limits.append(curb_speed if (curb and i == 0 and curb_speed) else speed_limit)
    cuts = [0.0, length] if split_at is None else [0.0, split_at, length]
    names = list(nodes) if split_at is None else [nodes[0], nodes[1], "c"]
    for k in range(len(cuts) - 1):
        for i in range(total):
            lt = [C if i == total - 1 else S, C if i == 0 else S]  # [left, right] in lane's frame
            net.add_lane(names[k], names[k + 1],
                         StraightLane([cuts[k], ys[i]], [cuts[k + 1], ys[i]], width=widths[i], line_types=lt,
                                      speed_limit=limits[i]))
    return net


def curve_network(n_lanes: int, radius: float, angle: float, speed_limit: float, lane_width: float = 3.7,
                  l_in: float = 150.0, l_out: float = 250.0, left: bool = True,
                  curve_speed: float | None = None) -> RoadNetwork:
    """Straight a->b (heading +x, ending at x=0), an arc b->c of ``radius`` (of the right-most lane's
    centre... measured on lane 0) turning by ``angle`` [rad] left or right, then straight c->d."""
    net = RoadNetwork()
    sign = 1.0 if left else -1.0
    center = np.array([0.0, sign * radius])
    for i in range(n_lanes):
        y = i * lane_width
        lt = [C if i == n_lanes - 1 else S, C if i == 0 else S]
        net.add_lane("a", "b", StraightLane([-l_in, y], [0.0, y], width=lane_width, line_types=lt,
                                            speed_limit=speed_limit))
        r_i = radius - sign * y
        start = -sign * np.pi / 2
        arc = CircularLane(center, r_i, start, start + sign * angle, clockwise=left, width=lane_width,
                           line_types=lt, speed_limit=curve_speed or speed_limit)
        net.add_lane("b", "c", arc)
        p_end = arc.position(arc.length, 0.0)
        h_end = arc.heading_at(arc.length)
        d = np.array([np.cos(h_end), np.sin(h_end)])
        net.add_lane("c", "d", StraightLane(p_end, p_end + l_out * d, width=lane_width, line_types=lt,
                                            speed_limit=speed_limit))
    return net


@dataclass
class Junction:
    """A 4-arm, one-lane-per-direction junction centred at the origin.

    Arm k lies at angle ``k * 90 deg`` (0 east, 1 north, 2 west, 3 south). Lane indexes:
    approach ``("in{k}", "stop{k}", 0)``, connector ``("stop{k}", "exit{j}", 0)``, exit ``("exit{j}", "out{j}", 0)``.
    From arm k: right turn -> j = k+1, straight -> k+2, left turn -> k+3 (mod 4).
    """

    net: RoadNetwork
    half_size: float
    lane_width: float
    connectors: set

    @staticmethod
    def approach(k: int) -> LaneIndex:
        return (f"in{k}", f"stop{k}", 0)

    @staticmethod
    def connector(k: int, turn: str) -> LaneIndex:
        j = (k + {"right": 1, "straight": 2, "left": 3}[turn]) % 4
        return (f"stop{k}", f"exit{j}", 0)

    @staticmethod
    def exit(k: int, turn: str) -> LaneIndex:
        j = (k + {"right": 1, "straight": 2, "left": 3}[turn]) % 4
        return (f"exit{j}", f"out{j}", 0)

    def route(self, k: int, turn: str) -> list:
        return [self.approach(k), self.connector(k, turn), self.exit(k, turn)]


def junction_network(speed_limit: float, access: float = 120.0, lane_width: float = 3.7,
                     corner_radius: float = 6.0, major_arms=(0, 2), turn_speed: float | None = None) -> Junction:
    """Build a :class:`Junction`. Priorities: major-arm straight/right 3, major left 2, minor straight/right 1,
    minor left 0 (the lower priority yields)."""
    net = RoadNetwork()
    w = lane_width
    d = corner_radius + w  # junction half size
    connectors = set()

    def rot(a):
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])

    for k in range(4):
        a = k * np.pi / 2
        r = rot(a)
        major = k in major_arms
        prio = 3 if major else 1
        net.add_lane(f"in{k}", f"stop{k}", StraightLane(r @ [d + access, w / 2], r @ [d, w / 2], width=w,
                                                        line_types=[S, C], speed_limit=speed_limit, priority=prio))
        net.add_lane(f"exit{k}", f"out{k}", StraightLane(r @ [d, -w / 2], r @ [d + access, -w / 2], width=w,
                                                         line_types=[S, C], speed_limit=speed_limit, priority=prio))
    ts = turn_speed or speed_limit
    for k in range(4):
        a = k * np.pi / 2
        r = rot(a)
        major = k in major_arms
        prio = 3 if major else 1
        # right turn to arm k+1: centre (d, d), radius d - w/2, phases -pi/2 -> -pi (clockwise in math frame)
        net.add_lane(f"stop{k}", f"exit{(k + 1) % 4}",
                     CircularLane(r @ [d, d], d - w / 2, a - np.pi / 2, a - np.pi, clockwise=False, width=w,
                                  line_types=[N, N], speed_limit=min(ts, 8.0), priority=prio))
        # straight to arm k+2
        net.add_lane(f"stop{k}", f"exit{(k + 2) % 4}",
                     StraightLane(r @ [d, w / 2], r @ [-d, w / 2], width=w, line_types=[N, N], speed_limit=ts,
                                  priority=prio))
        # left turn to arm k+3: centre (d, -d), radius d + w/2, phases pi/2 -> pi (counter-clockwise)
        net.add_lane(f"stop{k}", f"exit{(k + 3) % 4}",
                     CircularLane(r @ [d, -d], d + w / 2, a + np.pi / 2, a + np.pi, clockwise=True, width=w,
                                  line_types=[N, N], speed_limit=min(ts, 10.0), priority=prio - 1))
        for j in (1, 2, 3):
            connectors.add((f"stop{k}", f"exit{(k + j) % 4}", 0))
    return Junction(net, d, w, connectors)


def rear_from_lane(net: RoadNetwork, index: LaneIndex, s: float, rear_axle_to_center: float = 1.461):
    """Rear-axle position and heading of an ego whose box centre is at ``s`` on the lane."""
    lane = net.get_lane(index)
    h = float(lane.heading_at(s))
    c = lane.position(s, 0.0)
    return c - rear_axle_to_center * np.array([np.cos(h), np.sin(h)]), h
