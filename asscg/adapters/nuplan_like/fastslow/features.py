"""Vector features of the fast planner: an :class:`Observation` -> fixed-size numpy arrays in the ego frame.

Everything is expressed in the frame of the ego's rear axle at the current frame (x forward, y left) and cut to
the fast planner's perception range (:data:`FAST_RANGE_M`), much shorter than what the slow planner reads:

* ``ego`` [EGO_DIM]: 2 s of history (x, y, cos, sin of the relative heading, speed, lon accel, yaw rate) + the
  current lane's speed limit;
* ``agents`` [A, AGENT_DIM] + mask: the A nearest agents within range, each with its 2 s history
  (x, y, cos, sin, valid), box size, class and velocity;
* ``lanes`` [L, LANE_DIM] + mask: the L nearest lanes, their part within range resampled to P points
  (x, y, cos, sin), width, speed limit, on-route / connector flags and the state of a light on that lane;
* ``route`` [ROUTE_DIM]: the route centreline from 5 m behind to :data:`FAST_ROUTE_M` ahead, with speed limits;
* ``lights`` [NL, LIGHT_DIM] + mask: stop lines within range (position, state one-hot, on-route flag).

How many agents and lanes become tokens, and which lanes, is a :class:`FeatureSpec` (a planner's checkpoint names
its ``feature_version``): version 1 keeps the 10 nearest agents and the 6 nearest lanes; version 2 keeps 16 agents
and 12 lanes with the route's lanes first. At an intersection about 20 lanes lie within 40 m and version 1 kept
only 2 of the 3 on-route lanes, so a planner in a turn could not see the connector it was to follow nor most of
the lanes crossing it; where 14-24 agents lie within range (queues, curbs lined with parked cars) 10 agents left
out ones in the ego's own lane.

Positions are divided by :data:`POS_SCALE`, speeds by :data:`SPEED_SCALE`. :func:`featurize` raises
:class:`~asscg.core.protocols.ContractError` when the observation holds NaN/inf (it names the field).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from asscg.core.protocols import ContractError

from ..world.observation import HISTORY_FRAMES, Observation

FAST_RANGE_M = 40.0
"""Agents, lanes and lights farther than this from the ego [m] are invisible to the fast planner."""
FAST_ROUTE_M = 60.0
"""Route look-ahead of the fast planner [m]."""
POS_SCALE = 20.0
SPEED_SCALE = 10.0

N_AGENTS = 10  # feature version 1 (the committed planner's); see FEATURE_SPECS
N_LANES = 6
LANE_POINTS = 12
N_LIGHTS = 3
ROUTE_POINTS = 16

EGO_DIM = HISTORY_FRAMES * 7 + 1
AGENT_DIM = HISTORY_FRAMES * 5 + 6
LANE_DIM = LANE_POINTS * 4 + 7
ROUTE_DIM = ROUTE_POINTS * 5
LIGHT_DIM = 6
N_TOKENS = 1 + N_AGENTS + N_LANES + 1 + N_LIGHTS


@dataclass(frozen=True)
class FeatureSpec:
    """Which agents and lanes of an observation become tokens.

    Attributes:
        n_agents: agents kept, nearest first (within :data:`FAST_RANGE_M`).
        n_lanes: lanes kept (within range).
        route_lanes_first: keep the route's lanes before the others (each group nearest first); else nearest first.
    """

    n_agents: int
    n_lanes: int
    route_lanes_first: bool

    @property
    def n_tokens(self) -> int:
        """Scene tokens: ego + agents + lanes + route + lights."""
        return 1 + self.n_agents + self.n_lanes + 1 + N_LIGHTS


FEATURE_SPECS = {1: FeatureSpec(N_AGENTS, N_LANES, False), 2: FeatureSpec(16, 12, True)}
"""Feature versions by number (``FastPlannerConfig.feature_version``)."""


def feature_spec(version: int) -> FeatureSpec:
    """The spec of a feature version; a ``ValueError`` names the known ones."""
    try:
        return FEATURE_SPECS[int(version)]
    except (KeyError, ValueError, TypeError):
        raise ValueError(f"unknown fast-planner feature_version {version!r}; known: {sorted(FEATURE_SPECS)}") from None

_STATES = ("red", "yellow", "green")


def _frame(obs: Observation):
    o = np.asarray(obs.ego.rear_xy, np.float64)
    h = float(obs.ego.heading)
    c, s = np.cos(h), np.sin(h)
    rot = np.array([[c, s], [-s, c]])  # world -> ego
    return o, h, rot


def _to_ego(xy, o, rot):
    return (np.asarray(xy, np.float64) - o) @ rot.T


def _check_finite(name: str, arr) -> None:
    a = np.asarray(arr, np.float64)
    if not np.all(np.isfinite(a)):
        raise ContractError(f"nuplan_like_fastslow: observation field {name} contains NaN or inf")


def check_observation(obs: Observation) -> None:
    """Raise ``ContractError`` naming the first observation field that holds NaN/inf."""
    e = obs.ego
    for name in ("rear_xy", "center_xy", "velocity_xy", "acceleration_xy", "history"):
        _check_finite(f"ego.{name}", getattr(e, name))
    for name in ("heading", "speed", "yaw_rate"):
        _check_finite(f"ego.{name}", getattr(e, name))
    a = obs.agents
    for name in ("xy", "heading", "velocity", "history_xy", "history_heading", "length", "width"):
        _check_finite(f"agents.{name}", getattr(a, name))
    for name in ("route_xy", "route_heading", "route_speed_limit", "route_s"):
        _check_finite(name, getattr(obs, name))


def _resample(xy: np.ndarray, n: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] < 1e-6:
        return np.repeat(xy[:1], n, 0)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])], -1)


def _dirs(xy: np.ndarray) -> np.ndarray:
    d = np.gradient(xy, axis=0)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return np.where(n > 1e-9, d / np.maximum(n, 1e-9), np.array([[1.0, 0.0]]))


def featurize(obs: Observation, spec: FeatureSpec = FEATURE_SPECS[1]) -> dict[str, np.ndarray]:
    """The fast planner's inputs for one frame (float32 arrays, masks bool); see the module docstring."""
    check_observation(obs)
    n_agents, n_lanes = spec.n_agents, spec.n_lanes
    o, h0, rot = _frame(obs)
    e = obs.ego
    hist = np.asarray(e.history, np.float64)
    hxy = _to_ego(hist[:, 1:3], o, rot) / POS_SCALE
    dh = hist[:, 3] - h0
    ego = np.concatenate([np.stack([hxy[:, 0], hxy[:, 1], np.cos(dh), np.sin(dh), hist[:, 4] / SPEED_SCALE,
                                    hist[:, 5] / 4.0, hist[:, 6]], -1).ravel(),
                          [np.nan_to_num(obs.speed_limit, nan=15.0) / SPEED_SCALE]])

    agents = np.zeros((n_agents, AGENT_DIM))
    amask = np.zeros(n_agents, bool)
    ag = obs.agents
    if ag.n:
        d = np.linalg.norm(np.asarray(ag.xy) - np.asarray(e.center_xy)[None], axis=1)
        sel = np.flatnonzero(d < FAST_RANGE_M)[:n_agents]  # agents arrive sorted by distance
        for row, i in enumerate(sel):
            pxy = _to_ego(ag.history_xy[i], o, rot) / POS_SCALE
            ph = ag.history_heading[i] - h0
            valid = ag.history_valid[i].astype(np.float64)
            hist_f = np.stack([pxy[:, 0], pxy[:, 1], np.cos(ph), np.sin(ph), valid], -1) * valid[:, None]
            vel = (rot @ np.asarray(ag.velocity[i], np.float64)) / SPEED_SCALE
            agents[row] = np.concatenate([hist_f.ravel(), [ag.length[i] / 10.0, ag.width[i] / 2.0,
                                                           float(ag.kind[i] == "pedestrian"), vel[0], vel[1], 1.0]])
            amask[row] = True

    light_on_lane = {lt.lane_id: lt.state for lt in obs.lights}
    lanes = np.zeros((n_lanes, LANE_DIM))
    lmask = np.zeros(n_lanes, bool)
    cand = []
    for lane in obs.lanes:
        pts = _to_ego(lane.xy, o, rot)
        dist = np.linalg.norm(pts, axis=1)
        inside = dist < FAST_RANGE_M
        if inside.sum() >= 2:
            cand.append((float(dist.min()), lane, pts[inside]))
    if spec.route_lanes_first:
        cand.sort(key=lambda c: (not c[1].on_route, c[0]))
    else:
        cand.sort(key=lambda c: c[0])
    for row, (_, lane, pts) in enumerate(cand[:n_lanes]):
        rs = _resample(pts, LANE_POINTS)
        dd = _dirs(rs)
        state = light_on_lane.get(lane.lane_id)
        onehot = [float(state == s) for s in _STATES]
        lanes[row] = np.concatenate([np.concatenate([rs / POS_SCALE, dd], -1).ravel(),
                                     [lane.width / 3.5, lane.speed_limit / SPEED_SCALE, float(lane.on_route),
                                      float(lane.is_connector)], onehot])
        lmask[row] = True

    rs_ = np.asarray(obs.route_s)
    q = np.linspace(-5.0, FAST_ROUTE_M, ROUTE_POINTS)
    rxy = np.stack([np.interp(q, rs_, obs.route_xy[:, 0]), np.interp(q, rs_, obs.route_xy[:, 1])], -1)
    rxy = _to_ego(rxy, o, rot)
    rdir = _dirs(rxy)
    rlim = np.interp(q, rs_, obs.route_speed_limit) / SPEED_SCALE
    route = np.concatenate([rxy / POS_SCALE, rdir, rlim[:, None]], -1).ravel()

    lights = np.zeros((N_LIGHTS, LIGHT_DIM))
    gmask = np.zeros(N_LIGHTS, bool)
    route_ids = set(obs.route_ids)
    row = 0
    for lt in obs.lights:
        p = _to_ego(np.asarray(lt.stop_xy)[None], o, rot)[0]
        if np.linalg.norm(p) >= FAST_RANGE_M or row >= N_LIGHTS:
            continue
        lights[row] = [p[0] / POS_SCALE, p[1] / POS_SCALE] + [float(lt.state == s) for s in _STATES] + \
                      [float(lt.lane_id in route_ids)]
        gmask[row] = True
        row += 1
    out = {"ego": ego, "agents": agents, "agents_mask": amask, "lanes": lanes, "lanes_mask": lmask,
           "route": route, "lights": lights, "lights_mask": gmask}
    return {k: (v.astype(np.float32) if v.dtype != bool else v) for k, v in out.items()}


FEATURE_KEYS = ("ego", "agents", "agents_mask", "lanes", "lanes_mask", "route", "lights", "lights_mask")


def stack_features(items: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Batch per-frame feature dicts along a new first axis."""
    return {k: np.stack([it[k] for it in items]) for k in FEATURE_KEYS}
