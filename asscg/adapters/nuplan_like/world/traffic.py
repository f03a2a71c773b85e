"""Background traffic: what highway-env lacks for nuPlan-like scenes, built on its IDM/MOBIL vehicles.

* :class:`TrafficVehicle` -- IDM/MOBIL with **bumper gaps** (highway-env's gaps are centre to centre, so
  followers crash into long vehicles), **per-instance parameters** (``IDMParams``; instance attributes shadow
  the class constants, so ``IntersectionEnv._make_vehicles``' process-wide overwrite of ``IDMVehicle``'s
  ``DISTANCE_WANTED`` / ``COMFORT_ACC_*`` cannot change our rollouts -- see also :func:`isolated_idm_constants`),
  and speed clamped to [0, max] (no stopped-IDM jitter between +-0.3 m/s, no reversing).
* :class:`StaticVehicle` -- parked cars that never move (and cost nothing per step).
* :class:`Pedestrian` -- walks a scripted straight path (start delay, speed, optional pause).
* :class:`TrafficLight` -- phases (green / yellow / red) per approach; on red a non-collidable stop-line
  obstacle makes IDM stop at the line; the ego is never blocked by it (the world records red-light violations).
* :class:`CrosswalkGuard` -- a stop-line obstacle in front of a crosswalk while a pedestrian is on or about to
  step on it, so IDM yields to pedestrians instead of hitting them.
* :class:`YieldRegulator` -- priority yielding at junctions, vectorised (highway-env's ``RegulatedRoad``
  deep-copies vehicles for its predictions); the ego takes part as a priority holder but never yields.
* :class:`LaneChangeScript` / :class:`SpeedScript` -- time-triggered behaviour (pull into / out of the curb,
  a lead that brakes to a stop).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, fields

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from .ego import EgoVehicle

_IDM_CLASS_ATTRS = ("ACC_MAX", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN", "DISTANCE_WANTED", "TIME_WANTED", "DELTA",
                    "POLITENESS", "LANE_CHANGE_MIN_ACC_GAIN", "LANE_CHANGE_MAX_BRAKING_IMPOSED", "LANE_CHANGE_DELAY")


@contextlib.contextmanager
def isolated_idm_constants():
    """Save and restore ``IDMVehicle``'s class constants around code that may overwrite them (intersection envs)."""
    saved = {k: getattr(IDMVehicle, k) for k in _IDM_CLASS_ATTRS}
    try:
        yield
    finally:
        for k, v in saved.items():
            setattr(IDMVehicle, k, v)


@dataclass(frozen=True)
class IDMParams:
    """IDM/MOBIL parameters held per vehicle.

    Attributes:
        acc_max: comfortable acceleration a [m/s^2].
        decel: comfortable deceleration b [m/s^2] (> 0).
        jam_gap: bumper-to-bumper jam distance s0 [m].
        time_gap: desired time headway T [s].
        delta: acceleration exponent.
        politeness: MOBIL politeness p.
        lane_change_gain: MOBIL acceleration threshold [m/s^2].
        max_braking_imposed: MOBIL safety criterion [m/s^2].
        lane_change_delay: seconds between MOBIL decisions.
        hard_acc: absolute acceleration clip [m/s^2].
    """

    acc_max: float = 2.0
    decel: float = 3.0
    jam_gap: float = 3.0
    time_gap: float = 1.4
    delta: float = 4.0
    politeness: float = 0.2
    lane_change_gain: float = 0.3
    max_braking_imposed: float = 2.0
    lane_change_delay: float = 1.0
    hard_acc: float = 6.0

    @classmethod
    def sample(cls, rng: np.random.Generator, aggressive: float = 0.0) -> "IDMParams":
        """Random driver: ``aggressive`` in [0, 1] shortens gaps and raises accelerations."""
        a = float(np.clip(aggressive, 0.0, 1.0))
        return cls(
            acc_max=float(rng.uniform(1.4, 2.4) + 0.8 * a),
            decel=float(rng.uniform(2.5, 3.5)),
            jam_gap=float(rng.uniform(2.5, 4.0) - 1.0 * a),
            time_gap=float(rng.uniform(1.1, 1.7) - 0.4 * a),
            delta=float(rng.uniform(3.5, 4.5)),
            politeness=float(rng.uniform(0.0, 0.5) * (1 - a)),
            lane_change_gain=float(rng.uniform(0.2, 0.5)),
        )


class TrafficVehicle(IDMVehicle):
    """IDM/MOBIL vehicle with bumper gaps, per-instance parameters and non-negative speed."""

    kind = "vehicle"

    def __init__(self, road, position, heading=0.0, speed=0.0, target_lane_index=None, target_speed=None,
                 route=None, enable_lane_change=True, timer=None, *, params: IDMParams | None = None,
                 length: float = 5.0, width: float = 2.0, agent_id: str = ""):
        super().__init__(road, position, heading, speed, target_lane_index, target_speed, route,
                         enable_lane_change, timer)
        self.set_params(params or IDMParams())
        self.LENGTH = float(length)
        self.WIDTH = float(width)
        self.diagonal = float(np.hypot(self.LENGTH, self.WIDTH))
        self.agent_id = agent_id
        self.cruise_speed = float(self.target_speed)
        self.is_yielding = False

    def set_params(self, params: IDMParams) -> None:
        """Write ``params`` as instance attributes (they shadow ``IDMVehicle``'s class constants)."""
        self.params = params
        self.ACC_MAX = params.hard_acc
        self.COMFORT_ACC_MAX = params.acc_max
        self.COMFORT_ACC_MIN = -params.decel
        self.DISTANCE_WANTED = params.jam_gap
        self.TIME_WANTED = params.time_gap
        self.DELTA = params.delta
        self.POLITENESS = params.politeness
        self.LANE_CHANGE_MIN_ACC_GAIN = params.lane_change_gain
        self.LANE_CHANGE_MAX_BRAKING_IMPOSED = params.max_braking_imposed
        self.LANE_CHANGE_DELAY = params.lane_change_delay

    def randomize_behavior(self):  # parameters are sampled by the scenario generator instead
        pass

    def acceleration(self, ego_vehicle=None, front_vehicle=None, rear_vehicle=None) -> float:
        """IDM with the bumper gap ``centre distance - (L_ego + L_front) / 2``."""
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0.0
        v0 = getattr(ego_vehicle, "target_speed", 0.0) or 0.0
        if ego_vehicle.lane is not None and ego_vehicle.lane.speed_limit is not None:
            v0 = float(min(max(v0, 0.0), ego_vehicle.lane.speed_limit))  # np.clip of a scalar
        v = max(ego_vehicle.speed, 0.0)
        if v0 < 0.1:
            acc = self.COMFORT_ACC_MIN if v > 0.0 else -1.0  # brake at b to a stop; speed is clamped at 0
        else:
            acc = self.COMFORT_ACC_MAX * (1.0 - (v / v0) ** self.DELTA)
        if front_vehicle is not None:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            gap = d - 0.5 * (ego_vehicle.LENGTH + getattr(front_vehicle, "LENGTH", 2.0))
            acc -= self.COMFORT_ACC_MAX * (self.desired_gap(ego_vehicle, front_vehicle) / max(gap, 0.2)) ** 2
        return float(acc)

    def desired_gap(self, ego_vehicle, front_vehicle=None, projected: bool = True) -> float:
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        v = max(ego_vehicle.speed, 0.0)
        dv = float(np.dot(ego_vehicle.velocity - front_vehicle.velocity, ego_vehicle.direction)) if projected \
            else v - front_vehicle.speed
        return float(self.DISTANCE_WANTED + v * self.TIME_WANTED + v * dv / (2 * np.sqrt(ab)))

    def step(self, dt: float):
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0
        elif self.speed > self.MAX_SPEED:
            self.speed = self.MAX_SPEED


class StaticVehicle(Vehicle):
    """A parked vehicle: never moves, never updates its lane."""

    kind = "vehicle"

    def __init__(self, road, position, heading=0.0, *, length: float = 4.8, width: float = 2.0, agent_id: str = ""):
        super().__init__(road, position, heading, 0.0)
        self.LENGTH, self.WIDTH = float(length), float(width)
        self.diagonal = float(np.hypot(self.LENGTH, self.WIDTH))
        self.agent_id = agent_id
        self.check_collisions = False  # others still check against it

    def act(self, action=None):
        pass

    def step(self, dt: float):
        self.impact = None
        self.speed = 0.0


class Pedestrian(Vehicle):
    """A pedestrian walking a straight path: waits ``start_s``, walks at ``walk_speed``, may pause mid-way.

    Attributes:
        start_xy, end_xy: path end points [m]; it stands still after reaching ``end_xy``.
        start_s: time of departure in world time [s].
        pause_at, pause_s: fraction of the path at which it pauses, and for how long [s] (0 = no pause).
    """

    kind = "pedestrian"

    def __init__(self, road, start_xy, end_xy, *, walk_speed: float = 1.4, start_s: float = 0.0,
                 pause_at: float = 0.0, pause_s: float = 0.0, agent_id: str = ""):
        start_xy, end_xy = np.asarray(start_xy, float), np.asarray(end_xy, float)
        heading = float(np.arctan2(*(end_xy - start_xy)[::-1]))
        super().__init__(road, start_xy, heading, 0.0)
        self.LENGTH = self.WIDTH = 0.6
        self.diagonal = float(np.hypot(0.6, 0.6))
        self.start_xy, self.end_xy = start_xy, end_xy
        self.walk_speed, self.start_s = float(walk_speed), float(start_s)
        self.pause_at, self.pause_s = float(pause_at), float(pause_s)
        self.path_len = float(np.linalg.norm(end_xy - start_xy))
        self.walked = 0.0
        self.paused = 0.0
        self.clock = 0.0
        self.agent_id = agent_id
        self.check_collisions = False  # vehicles check against it

    def act(self, action=None):
        pass

    def step(self, dt: float):
        self.clock += dt
        self.impact = None
        moving = self.clock >= self.start_s and self.walked < self.path_len
        if moving and self.pause_s > 0 and self.walked >= self.pause_at * self.path_len and self.paused < self.pause_s:
            self.paused += dt
            moving = False
        if moving:
            step = min(self.walk_speed * dt, self.path_len - self.walked)
            self.walked += step
            self.position = self.start_xy + (self.end_xy - self.start_xy) * (self.walked / max(self.path_len, 1e-9))
            self.speed = self.walk_speed
        else:
            self.speed = 0.0

    def future_positions(self, times: np.ndarray) -> np.ndarray:
        """[len(times), 2] scripted positions at ``clock + times`` (privileged knowledge)."""
        out = []
        walked, paused, clock = self.walked, self.paused, self.clock
        prev = 0.0
        for t in np.asarray(times, float):
            dt = t - prev
            prev = t
            n = max(1, int(round(dt / 0.05)))
            for _ in range(n):
                h = dt / n
                clock += h
                moving = clock >= self.start_s and walked < self.path_len
                if moving and self.pause_s > 0 and walked >= self.pause_at * self.path_len and paused < self.pause_s:
                    paused += h
                    moving = False
                if moving:
                    walked = min(self.path_len, walked + self.walk_speed * h)
            out.append(self.start_xy + (self.end_xy - self.start_xy) * (walked / max(self.path_len, 1e-9)))
        return np.array(out)


class StopLine(Obstacle):
    """A non-collidable, non-solid obstacle IDM stops for (traffic lights, occupied crosswalks)."""

    kind = "stop_line"

    def __init__(self, road, position, heading: float, width: float = 3.5):
        super().__init__(road, position, heading, 0.0)
        self.LENGTH, self.WIDTH = 0.5, float(width)
        self.diagonal = float(np.hypot(self.LENGTH, self.WIDTH))
        self.collidable = False
        self.solid = False
        self.check_collisions = False


def agent_kind(obj, default: str = "") -> str:
    """The world's tag of a road object: its class's ``kind`` ("vehicle", "pedestrian", "stop_line") for the
    world's own classes (traffic, parked, pedestrians, stop lines, the ego), ``default`` for any other."""
    return obj.kind if isinstance(obj, (TrafficVehicle, StaticVehicle, Pedestrian, StopLine, EgoVehicle)) else default


@dataclass
class TrafficLight:
    """A signal head for a set of approach lanes, with a fixed cycle.

    Attributes:
        light_id: identifier.
        lanes: approach lane indexes it controls (the stop line is at each lane's end).
        green_s, yellow_s, red_s: phase durations [s]; the cycle is green -> yellow -> red.
        offset_s: the cycle's phase at world time 0 [s].
    """

    light_id: str
    lanes: tuple
    green_s: float
    yellow_s: float
    red_s: float
    offset_s: float = 0.0

    def state_at(self, t: float) -> str:
        c = (t + self.offset_s) % (self.green_s + self.yellow_s + self.red_s)
        if c < self.green_s:
            return "green"
        if c < self.green_s + self.yellow_s:
            return "yellow"
        return "red"

    def time_to_change(self, t: float) -> float:
        c = (t + self.offset_s) % (self.green_s + self.yellow_s + self.red_s)
        for bound in (self.green_s, self.green_s + self.yellow_s, self.green_s + self.yellow_s + self.red_s):
            if c < bound:
                return bound - c
        return 0.0


class LightController:
    """Adds a :class:`StopLine` at the end of every red approach lane, removes it on green."""

    def __init__(self, road: Road, lights: list[TrafficLight]):
        self.road = road
        self.lights = lights
        self._lines: dict[tuple, StopLine] = {}

    def update(self, t: float) -> None:
        for light in self.lights:
            red = light.state_at(t) == "red"
            for idx in light.lanes:
                have = idx in self._lines
                if red and not have:
                    lane = self.road.network.get_lane(idx)
                    s = lane.length - 0.5
                    line = StopLine(self.road, lane.position(s, 0.0), lane.heading_at(s), lane.width_at(s))
                    self._lines[idx] = line
                    self.road.objects.append(line)
                elif not red and have:
                    self.road.objects.remove(self._lines.pop(idx))

    def states(self, t: float) -> dict[str, str]:
        return {light.light_id: light.state_at(t) for light in self.lights}


class CrosswalkGuard:
    """Blocks IDM traffic in front of a crosswalk while a pedestrian is on it or about to step on it."""

    def __init__(self, road: Road, lanes: list, s_line: list, pedestrians: list, center_xy, half_len: float,
                 axis_xy, guard_m: float = 2.5):
        self.road, self.lanes, self.s_line, self.pedestrians = road, lanes, s_line, pedestrians
        self.center = np.asarray(center_xy, float)
        self.axis = np.asarray(axis_xy, float) / np.linalg.norm(axis_xy)
        self.half_len, self.guard_m = half_len, guard_m
        self._lines: list[StopLine] = []

    def occupied(self) -> bool:
        for p in self.pedestrians:
            rel = p.position - self.center
            along = float(np.dot(rel, self.axis))
            about_to_go = p.clock >= p.start_s - 1.5 and p.walked < p.path_len
            if abs(along) <= self.half_len + self.guard_m and about_to_go:
                return True
        return False

    def update(self, t: float) -> None:
        occ = self.occupied()
        if occ and not self._lines:
            for idx, s in zip(self.lanes, self.s_line):
                lane = self.road.network.get_lane(idx)
                line = StopLine(self.road, lane.position(s, 0.0), lane.heading_at(s), lane.width_at(s))
                self._lines.append(line)
                self.road.objects.append(line)
        elif not occ and self._lines:
            for line in self._lines:
                self.road.objects.remove(line)
            self._lines = []


class YieldRegulator:
    """Priority yielding among vehicles near a junction, from constant-velocity predictions (vectorised).

    Every ``period_s`` it predicts all vehicles within ``radius`` of ``center`` for ``horizon_s`` at constant
    velocity; for each pair whose predicted centres come closer than ``0.6 * (L1 + L2)`` the one on the
    lower-priority lane (or, on equal priority, the one behind) yields: target speed 0 until the conflict is
    gone. The ego holds its lane's priority but is never told to yield (its planner decides).
    """

    def __init__(self, road: Road, center_xy, radius: float = 45.0, horizon_s: float = 3.0, period_s: float = 0.5):
        self.road, self.center = road, np.asarray(center_xy, float)
        self.radius, self.horizon_s, self.period_s = radius, horizon_s, period_s
        self._next_t = -1e9

    def update(self, t: float) -> None:
        if t + 1e-9 < self._next_t:
            return
        self._next_t = t + self.period_s
        vs = [v for v in self.road.vehicles
              if agent_kind(v) == "vehicle" and not isinstance(v, StaticVehicle)
              and np.linalg.norm(v.position - self.center) < self.radius]
        for v in vs:
            if isinstance(v, TrafficVehicle) and v.is_yielding:
                v.is_yielding = False
                v.target_speed = v.cruise_speed
        if len(vs) < 2:
            return
        pos = np.array([v.position for v in vs])
        vel = np.array([v.velocity for v in vs])
        lengths = np.array([v.LENGTH for v in vs])
        times = np.arange(0.25, self.horizon_s + 1e-9, 0.25)
        traj = pos[None] + times[:, None, None] * vel[None]  # [T, N, 2]
        diff = traj[:, :, None, :] - traj[:, None, :, :]
        dist = np.linalg.norm(diff, axis=-1).min(axis=0)  # [N, N]
        thr = 0.6 * (lengths[:, None] + lengths[None, :])
        n = len(vs)
        for i in range(n):
            for j in range(i + 1, n):
                if dist[i, j] >= thr[i, j]:
                    continue
                a, b = vs[i], vs[j]
                if a.lane_index[:2] == b.lane_index[:2] or _same_road(a, b):
                    continue  # same lane: IDM handles following
                pa = getattr(a.lane, "priority", 0)
                pb = getattr(b.lane, "priority", 0)
                if pa != pb:
                    yielder = a if pa < pb else b
                else:
                    yielder = a if a.front_distance_to(b) > b.front_distance_to(a) else b
                if isinstance(yielder, TrafficVehicle) and not isinstance(yielder, _Scripted):
                    yielder.is_yielding = True
                    yielder.target_speed = 0.0


def _same_road(a, b) -> bool:
    ta = getattr(a, "target_lane_index", None)
    tb = getattr(b, "target_lane_index", None)
    return ta is not None and tb is not None and ta[:2] == tb[:2] and a.lane_index[0] == b.lane_index[0]


class _Scripted:
    """Marker mix-in: the regulator does not override the target speed of scripted vehicles."""


class ScriptedVehicle(_Scripted, TrafficVehicle):
    """A :class:`TrafficVehicle` whose target speed / lane follow time-triggered scripts."""


@dataclass
class SpeedScript:
    """At world time ``t_s`` set ``vehicle.target_speed`` (and its cruise speed) to ``speed``."""

    vehicle: TrafficVehicle
    t_s: float
    speed: float
    done: bool = False

    def update(self, t: float) -> None:
        if not self.done and t >= self.t_s:
            self.vehicle.target_speed = self.speed
            self.vehicle.cruise_speed = self.speed
            self.done = True


@dataclass
class LaneChangeScript:
    """At world time ``t_s`` send ``vehicle`` to ``lane_index``; once there, set its target speed to ``speed``."""

    vehicle: TrafficVehicle
    t_s: float
    lane_index: tuple
    speed: float | None = None
    started: bool = False
    done: bool = False

    def update(self, t: float) -> None:
        v = self.vehicle
        if not self.started and t >= self.t_s:
            v.target_lane_index = self.lane_index
            v.enable_lane_change = False
            self.started = True
        if self.started and not self.done and self.speed is not None:
            lane = v.road.network.get_lane(self.lane_index)
            if abs(lane.local_coordinates(v.position)[1]) < 0.5:
                v.target_speed = v.cruise_speed = self.speed
                self.done = True


def dataclass_dict(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


class FastRoad(Road):
    """``Road`` with vectorised neighbour search and a vectorised collision broad phase.

    Results are identical to highway-env's loops (same candidates, same tie-breaking, same pair order for
    ``handle_collisions``); only the per-object Python work is replaced by numpy over all objects.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._snap = None
        self._offsets: dict = {}  # lane index -> the lanes searched with it (the network does not change)

    def _snapshot(self):
        from highway_env.vehicle.objects import Landmark

        objs = [o for o in self.vehicles + self.objects if not isinstance(o, Landmark)]
        pos = np.array([o.position for o in objs], dtype=np.float64).reshape(-1, 2)
        # the last item caches, per searched lane, (on-lane mask, s) of every object at these positions
        self._snap = (objs, pos, {id(o): i for i, o in enumerate(objs)}, {})
        return self._snap

    def act(self) -> None:
        self._snapshot()
        for vehicle in self.vehicles:
            vehicle.act()
        self._snap = None

    def _lanes_offsets(self, lane_index, lane) -> list:
        """The lanes searched for neighbours on ``lane_index`` with the offsets of their arc lengths (highway-env's
        order: the lane, its next lanes, its previous lanes)."""
        key = (lane_index, bool(self.neighbour_vehicles_connected_lanes))
        out = self._offsets.get(key)
        if out is not None and out[0][0] is lane:
            return out
        out = [(lane, 0.0)]
        if self.neighbour_vehicles_connected_lanes:
            _from, _to, _id = lane_index
            for next_lanes in self.network.graph.get(_to, {}).values():
                if _id < len(next_lanes):
                    out.append((next_lanes[_id], lane.length))
                elif next_lanes:
                    out.append((next_lanes[0], lane.length))
            for to_dict in self.network.graph.values():
                if _from in to_dict:
                    prev_lanes = to_dict[_from]
                    if _id < len(prev_lanes):
                        prev_lane = prev_lanes[_id]
                    elif prev_lanes:
                        prev_lane = prev_lanes[0]
                    else:
                        continue
                    out.append((prev_lane, -prev_lane.length))
        self._offsets[key] = out
        return out

    def neighbour_vehicles(self, vehicle, lane_index=None):
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        objs, pos, index, on_lane = self._snap if self._snap is not None else self._snapshot_tmp()
        lane = self.network.get_lane(lane_index)
        s = lane.local_coordinates(vehicle.position)[0]
        n = len(objs)
        s_all = np.full(n, np.nan)
        matched = np.zeros(n, bool)
        for search_lane, offset in self._lanes_offsets(lane_index, lane):
            hit = on_lane.get(id(search_lane))
            if hit is None:  # the same positions on the same lane: computed once per snapshot
                sv, lat = _local_coords(search_lane, pos)
                near = (np.abs(lat) <= _width(search_lane) / 2 + 1.0) & (-search_lane.VEHICLE_LENGTH <= sv) & \
                       (sv < search_lane.length + search_lane.VEHICLE_LENGTH)
                hit = on_lane[id(search_lane)] = (near, sv, search_lane)
            near, sv, _ = hit
            on = near & ~matched
            s_all[on] = sv[on] + offset
            matched |= on
        me = index.get(id(vehicle))
        if me is not None:
            matched[me] = False
        cand = np.flatnonzero(matched)
        if cand.size == 0:
            return None, None
        sv = s_all[cand]
        v_front = v_rear = None
        fr = cand[sv >= s]
        if fr.size:
            vals = s_all[fr]
            best = fr[vals == vals.min()][-1]
            v_front = objs[best]
        re = cand[sv < s]
        if re.size:
            vals = s_all[re]
            best = re[vals == vals.max()][0]
            v_rear = objs[best]
        return v_front, v_rear

    def _snapshot_tmp(self):
        snap = self._snapshot()
        self._snap = None
        return snap

    def step(self, dt: float) -> None:
        for vehicle in self.vehicles:
            vehicle.step(dt)
        vs = self.vehicles
        n = len(vs)
        if n == 0:
            return
        pos = np.array([v.position for v in vs], dtype=np.float64)
        diag = np.array([v.diagonal for v in vs])
        speed = np.array([v.speed for v in vs])
        dist = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(-1))
        near = dist <= (diag[:, None] + diag[None, :]) / 2 + speed[:, None] * dt
        solid_objs = [o for o in self.objects if o.collidable]
        for i in range(n):
            js = np.flatnonzero(near[i, i + 1:]) + i + 1
            for j in js:
                vs[i].handle_collisions(vs[j], dt)
            for other in solid_objs:
                vs[i].handle_collisions(other, dt)


def _local_coords(lane, pos: np.ndarray):
    from highway_env.road.lane import CircularLane, StraightLane

    if isinstance(lane, StraightLane) and type(lane).local_coordinates is StraightLane.local_coordinates:
        delta = pos - lane.start
        return delta @ lane.direction, delta @ lane.direction_lateral
    if isinstance(lane, CircularLane):
        delta = pos - lane.center
        phi = np.arctan2(delta[:, 1], delta[:, 0])
        phi = lane.start_phase + ((phi - lane.start_phase + np.pi) % (2 * np.pi) - np.pi)
        r = np.linalg.norm(delta, axis=1)
        return lane.direction * (phi - lane.start_phase) * lane.radius, lane.direction * (lane.radius - r)
    out = np.array([lane.local_coordinates(p) for p in pos]).reshape(-1, 2)
    return out[:, 0], out[:, 1]


def _width(lane) -> float:
    return float(lane.width_at(0.0))
