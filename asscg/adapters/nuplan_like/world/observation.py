"""What planners see: frozen, simulator-free observations (and a separate privileged view for oracles).

:class:`Observation` holds the ego state with 2 s of history, the agents within :data:`PERCEPTION_RANGE_M` with
their histories, class, box and velocity, the lanes within :data:`LANE_RANGE_M` (polylines, widths, speed limits,
on-route flags), the route (lane ids and the centreline polyline), traffic-light states at their stop lines,
crosswalks, and the frame index. All arrays are read-only copies; nothing references simulator objects.

:class:`PrivilegedState` (for ``privileged`` planners such as the expert, and for oracle gates) adds every agent
regardless of range, the lights' phase timing, the pedestrians' scripted futures and the IDM parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HISTORY_FRAMES = 21  # 2 s at 10 Hz plus the current frame
PERCEPTION_RANGE_M = 80.0
LANE_RANGE_M = 80.0
ROUTE_BEHIND_M = 20.0
ROUTE_AHEAD_M = 300.0


def _ro(a, dtype=np.float64) -> np.ndarray:
    arr = np.array(a, dtype=dtype, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class EgoObs:
    """The ego at the current frame, with history.

    Attributes:
        rear_xy, center_xy: [2] rear axle and box centre [m]; heading [rad]; speed [m/s];
        velocity_xy, acceleration_xy: [2] centre velocity [m/s] / acceleration [m/s^2], world frame;
        yaw_rate [rad/s]; steering [rad]; length, width, wheelbase, rear_axle_to_center [m].
        history: [H, 7] oldest first, last row = now: (t_rel [s], rear x, rear y, heading, speed, lon accel,
            yaw rate); rows before the first recorded frame repeat it.
    """

    rear_xy: np.ndarray
    center_xy: np.ndarray
    heading: float
    speed: float
    velocity_xy: np.ndarray
    acceleration_xy: np.ndarray
    yaw_rate: float
    steering: float
    length: float
    width: float
    wheelbase: float
    rear_axle_to_center: float
    history: np.ndarray


@dataclass(frozen=True)
class AgentsObs:
    """N agents (vehicles, pedestrians), sorted by distance to the ego.

    Attributes:
        ids, kind: [N] track ids and classes ("vehicle", "pedestrian").
        length, width: [N] box sizes [m]. xy: [N, 2] box centres [m]; heading [N]; velocity: [N, 2] [m/s].
        history_xy: [N, H, 2]; history_heading: [N, H]; history_valid: [N, H] bool (oldest first).
    """

    ids: tuple
    kind: tuple
    length: np.ndarray
    width: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    history_xy: np.ndarray
    history_heading: np.ndarray
    history_valid: np.ndarray

    @property
    def n(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class LaneObs:
    """A lane near the ego: centreline [P, 2] and headings [P] (whole lane), width [m], speed limit [m/s]."""

    lane_id: str
    xy: np.ndarray
    heading: np.ndarray
    width: float
    speed_limit: float
    on_route: bool
    is_connector: bool
    successors: tuple


@dataclass(frozen=True)
class LightObs:
    """A signal at a stop line: the controlled lane, the stop-line point [m] and "green" | "yellow" | "red"."""

    light_id: str
    lane_id: str
    stop_xy: np.ndarray
    state: str


@dataclass(frozen=True)
class Observation:
    """One frame of what a (non-privileged) planner sees.

    Attributes:
        scene_id, scenario_type: the scene. frame: 0..149 (negative during warm-up). time_s: frame * 0.1 [s].
        ego: the ego. agents: agents within range. lanes: lanes within range.
        route_ids: the route's lane ids in order. route_xy: [P, 2] route centreline from 20 m behind the ego's
            projection to 300 m ahead (1 m spacing); route_heading: [P]; route_speed_limit: [P] [m/s];
            route_s: [P] arc length relative to the ego's projection [m]; route_lane: [P] index into route_ids.
        lights: signals. crosswalks: [4, 2] polygons. speed_limit: of the ego's current lane [m/s].
    """

    scene_id: str
    scenario_type: str
    frame: int
    time_s: float
    ego: EgoObs
    agents: AgentsObs
    lanes: tuple
    route_ids: tuple
    route_xy: np.ndarray
    route_heading: np.ndarray
    route_speed_limit: np.ndarray
    route_s: np.ndarray
    route_lane: np.ndarray
    lights: tuple
    crosswalks: tuple
    speed_limit: float


@dataclass(frozen=True)
class PrivilegedState:
    """The oracle view: everything in ``observation`` plus what sensors would not give.

    Attributes:
        observation: the frame's observation built with an unlimited perception range.
        world_time_s: simulator time (warm-up start = 0) [s].
        light_phases: light id -> (green_s, yellow_s, red_s, offset_s); state at world time t is
            ``TrafficLight.state_at(t)``.
        pedestrian_future: pedestrian id -> [80, 2] scripted positions at +0.1 .. +8.0 s.
        idm_params: agent id -> dict of its IDM parameters (absent for parked cars / pedestrians).
        target_speed: agent id -> current IDM target speed [m/s].
    """

    observation: Observation
    world_time_s: float
    light_phases: dict
    pedestrian_future: dict
    idm_params: dict
    target_speed: dict


def route_geometry(world) -> dict:
    """The full route polyline of a world (cached on it)."""
    cache = getattr(world, "_route_geom", None)
    if cache is not None:
        return cache
    xs, hs, vs, ls = [], [], [], []
    for k, rid in enumerate(world.route_ids):
        lane = world.lanes[rid]
        start = 1 if xs else 0
        xs.append(lane.xy[start:])
        hs.append(lane.heading[start:])
        vs.append(np.full(len(lane.xy) - start, lane.speed_limit))
        ls.append(np.full(len(lane.xy) - start, k))
    xy = np.concatenate(xs)
    hd = np.unwrap(np.concatenate(hs))
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    geom = {"xy": xy, "heading": hd, "speed_limit": np.concatenate(vs), "s": s, "lane": np.concatenate(ls)}
    world._route_geom = geom
    return geom


def project(xy_path: np.ndarray, s_path: np.ndarray, point: np.ndarray) -> tuple[float, float, int]:
    """(s, signed lateral offset (left +), segment index) of ``point`` on a polyline."""
    d = xy_path[1:] - xy_path[:-1]
    l2 = np.maximum((d * d).sum(1), 1e-12)
    rel = point[None, :] - xy_path[:-1]
    u = np.clip((rel * d).sum(1) / l2, 0.0, 1.0)
    proj = xy_path[:-1] + u[:, None] * d
    dist2 = ((point[None, :] - proj) ** 2).sum(1)
    i = int(np.argmin(dist2))
    seg_len = np.sqrt(l2[i])
    t = d[i] / seg_len
    lat = float(t[0] * (point[1] - proj[i, 1]) - t[1] * (point[0] - proj[i, 0]))
    return float(s_path[i] + u[i] * seg_len), lat, i


def project_many(xy_path: np.ndarray, s_path: np.ndarray, points: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`project` of every point [A, 2] at once: ([A] s, [A] lateral offsets, [A] segment indices), element
    by element the same operations (and values) as ``project`` of each point."""
    points = np.asarray(points)
    d = xy_path[1:] - xy_path[:-1]
    l2 = np.maximum((d * d).sum(1), 1e-12)
    rel = points[:, None, :] - xy_path[None, :-1]
    u = np.clip((rel * d[None]).sum(-1) / l2[None], 0.0, 1.0)
    proj = xy_path[None, :-1] + u[..., None] * d[None]
    dist2 = ((points[:, None, :] - proj) ** 2).sum(-1)
    i = np.argmin(dist2, axis=1)
    a = np.arange(len(points))
    seg_len = np.sqrt(l2[i])
    t = d[i] / seg_len[:, None]
    p_i = proj[a, i]
    lat = t[:, 0] * (points[:, 1] - p_i[:, 1]) - t[:, 1] * (points[:, 0] - p_i[:, 0])
    return s_path[i] + u[a, i] * seg_len, lat, i


def _ego_obs(world) -> EgoObs:
    snaps = world.snapshots[-HISTORY_FRAMES:]
    pad = HISTORY_FRAMES - len(snaps)
    snaps = [snaps[0]] * pad + snaps
    now = world.snapshots[-1]
    hist = []
    for s in snaps:
        lon = s.__dict__.get("_lon_acc")  # a pure function of the snapshot: computed once
        if lon is None:
            lon = s._lon_acc = float(np.dot(s.ego_acc, [np.cos(s.ego_heading), np.sin(s.ego_heading)]))
        hist.append([s.time_s - now.time_s, s.ego_rear[0], s.ego_rear[1], s.ego_heading, s.ego_speed, lon,
                     s.ego_yaw_rate])
    p = world.ego.params
    return EgoObs(_ro(now.ego_rear), _ro(now.ego_center), now.ego_heading, now.ego_speed, _ro(now.ego_vel),
                  _ro(now.ego_acc), now.ego_yaw_rate, now.ego_steering, p.length, p.width, p.wheelbase,
                  p.rear_axle_to_center, _ro(hist))


def _agents_obs(world, radius: float | None) -> AgentsObs:
    now = world.snapshots[-1]
    m = len(world.agents)
    if m == 0:
        z = np.zeros
        return AgentsObs((), (), _ro(z(0)), _ro(z(0)), _ro(z((0, 2))), _ro(z(0)), _ro(z((0, 2))),
                         _ro(z((0, HISTORY_FRAMES, 2))), _ro(z((0, HISTORY_FRAMES))),
                         _ro(z((0, HISTORY_FRAMES)), bool))
    dist = np.linalg.norm(now.agent_xy - now.ego_center[None], axis=1)
    sel = np.argsort(dist, kind="stable")
    if radius is not None:
        sel = sel[dist[sel] < radius]
    snaps = world.snapshots[-HISTORY_FRAMES:]
    pad = HISTORY_FRAMES - len(snaps)
    hx = np.stack([s.agent_xy[sel] for s in snaps], axis=1) if len(sel) else np.zeros((0, len(snaps), 2))
    hh = np.stack([s.agent_heading[sel] for s in snaps], axis=1) if len(sel) else np.zeros((0, len(snaps)))
    valid = np.ones((len(sel), HISTORY_FRAMES), bool)
    if pad:
        hx = np.concatenate([np.repeat(hx[:, :1], pad, 1), hx], 1)
        hh = np.concatenate([np.repeat(hh[:, :1], pad, 1), hh], 1)
        valid[:, :pad] = False
    return AgentsObs(tuple(world.agent_ids[i] for i in sel), tuple(world.agent_kind[i] for i in sel),
                     _ro(world.agent_length[sel]), _ro(world.agent_width[sel]), _ro(now.agent_xy[sel]),
                     _ro(now.agent_heading[sel]), _ro(now.agent_vel[sel]), _ro(hx), _ro(hh), _ro(valid, bool))


def _lanes_within(world, center: np.ndarray, radius: float) -> list:
    """The world's lanes with a centreline point within ``radius`` of ``center`` (in the world's lane order):
    ``min_i |xy_i - center|^2 <= radius^2`` per lane, the squared distances of all lanes' points at once (a
    minimum does not depend on the order it is taken in; squares carry no sign of zero)."""
    geoms = list(world.lanes.values())
    cache = world.__dict__.get("_lane_points")
    if cache is None or len(cache[0]) != len(geoms) or any(a is not b for a, b in zip(cache[0], geoms)):
        sizes = [len(g.xy) for g in geoms]
        pts = np.concatenate([g.xy for g in geoms]) if geoms and min(sizes) > 0 else None
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp) if pts is not None else None
        cache = world._lane_points = (geoms, pts, starts)
    if cache[1] is None:  # no lanes, or an empty one (np.min raises there): one lane at a time
        return [g for g in geoms if np.min(np.sum((g.xy - center[None]) ** 2, axis=1)) <= radius ** 2]
    d_min = np.minimum.reduceat(np.sum((cache[1] - center[None]) ** 2, axis=1), cache[2])
    return [g for g, d in zip(geoms, (d_min <= radius ** 2).tolist()) if d]


def _stop_points(world) -> list:
    """The stop-line points of the world's signals (fixed geometry: computed once)."""
    cache = world.__dict__.get("_stop_points")
    if cache is None or cache[0] is not world.setup.stop_lines:
        pts = [world.road.network.get_lane(idx).position(s_line, 0.0) for idx, s_line, _ in world.setup.stop_lines]
        cache = world._stop_points = (world.setup.stop_lines, pts)
    return cache[1]


def build_observation(world, radius: float | None = PERCEPTION_RANGE_M) -> Observation:
    """The observation of the world's current frame."""
    now = world.snapshots[-1]
    ego = _ego_obs(world)
    agents = _agents_obs(world, radius)
    route_set = set(world.route_ids)
    lanes = []
    lane_r = LANE_RANGE_M if radius is not None else np.inf
    for geom in _lanes_within(world, now.ego_center, lane_r):
        lanes.append(LaneObs(geom.lane_id, geom.xy, geom.heading, geom.width, geom.speed_limit,
                             geom.lane_id in route_set, geom.is_connector, geom.successors))
    rg = route_geometry(world)
    s_ego, _, _ = project(rg["xy"], rg["s"], now.ego_rear)
    keep = (rg["s"] >= s_ego - ROUTE_BEHIND_M) & (rg["s"] <= s_ego + ROUTE_AHEAD_M)
    lights = []
    for (idx, s_line, light_id), stop_xy in zip(world.setup.stop_lines, _stop_points(world)):
        lights.append(LightObs(light_id, f"{idx[0]}:{idx[1]}:{idx[2]}", _ro(stop_xy),
                               now.lights.get(light_id, "green")))
    lane_now = world.lanes.get(now.ego_lane)
    return Observation(
        scene_id=world.scene_id, scenario_type=world.setup.scenario_type, frame=int(now.frame),
        time_s=round(now.frame * 0.1, 6), ego=ego, agents=agents, lanes=tuple(lanes), route_ids=world.route_ids,
        route_xy=_ro(rg["xy"][keep]), route_heading=_ro(rg["heading"][keep]),
        route_speed_limit=_ro(rg["speed_limit"][keep]), route_s=_ro(rg["s"][keep] - s_ego),
        route_lane=_ro(rg["lane"][keep], np.int64), lights=tuple(lights),
        crosswalks=tuple(_ro(c) for c in world.setup.crosswalks),
        speed_limit=float(lane_now.speed_limit) if lane_now is not None else float("nan"))


def build_privileged(world) -> PrivilegedState:
    """The oracle view of the world's current frame (unlimited range, scripted futures, light timing)."""
    from .traffic import Pedestrian, TrafficVehicle

    obs = build_observation(world, radius=None)
    times = np.arange(1, 81) * 0.1
    peds, params, targets = {}, {}, {}
    for aid, v in zip(world.agent_ids, world.agents):
        if isinstance(v, Pedestrian):
            peds[aid] = _ro(v.future_positions(times))
        if isinstance(v, TrafficVehicle):
            params[aid] = dict(vars(v.params))
            targets[aid] = float(v.target_speed)
    phases = {lt.light_id: (lt.green_s, lt.yellow_s, lt.red_s, lt.offset_s) for lt in world.setup.lights}
    return PrivilegedState(obs, float(world.time_s), phases, peds, params, targets)
