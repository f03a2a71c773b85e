"""Builders of hand-made episodes for the metric tests (no tests here)."""

from __future__ import annotations

import numpy as np

from asscg.adapters.nuplan_like.world.lanemap import LaneMap
from asscg.adapters.nuplan_like.world.states import AgentStates, EgoStates, EpisodeStates

DT = 0.1
EGO_L, EGO_W, EGO_R = 4.8, 2.0, 1.5


def times(n: int) -> np.ndarray:
    return np.arange(n) * DT


def ego_from_xy(x, y, heading=None, *, vel=None, acc=None, yaw_rate=None) -> EgoStates:
    """Ego from centre positions [T]; velocity, acceleration and yaw rate by finite differences unless given."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    n = len(x)
    t = times(n)
    grad = (lambda a: np.gradient(a, DT, axis=0)) if n > 1 else (lambda a: np.zeros_like(a))
    heading = np.zeros(n) if heading is None else np.broadcast_to(np.asarray(heading, float), (n,))
    xy = np.stack([x, y], -1)
    vel = grad(xy) if vel is None else np.broadcast_to(np.asarray(vel, float), (n, 2))
    acc = grad(vel) if acc is None else np.broadcast_to(np.asarray(acc, float), (n, 2))
    yaw_rate = grad(np.unwrap(heading)) if yaw_rate is None else np.broadcast_to(np.asarray(yaw_rate, float), (n,))
    return EgoStates.from_center(t, xy, heading, vel, acc, yaw_rate, length=EGO_L, width=EGO_W,
                                 rear_axle_to_center=EGO_R)


def ego_const(n: int, v: float, x0: float = 0.0, y0: float = 0.0) -> EgoStates:
    """Ego along +x at constant speed v [m/s]."""
    t = times(n)
    return ego_from_xy(x0 + v * t, np.full(n, y0), vel=(v, 0.0), acc=(0.0, 0.0), yaw_rate=0.0)


def track(n: int, x0: float, y0: float, vx: float = 0.0, vy: float = 0.0, *, kind: str = "vehicle",
          length: float = 4.5, width: float = 1.9, heading: float | None = None, present=None) -> dict:
    t = times(n)
    if heading is None:
        heading = float(np.arctan2(vy, vx)) if (vx or vy) else 0.0
    return dict(xy=np.stack([x0 + vx * t, y0 + vy * t], -1), heading=np.full(n, heading),
                vel=np.tile([vx, vy], (n, 1)), kind=kind, length=length, width=width,
                present=np.ones(n, bool) if present is None else np.asarray(present, bool))


def agents_of(n: int, tracks: list[dict]) -> AgentStates:
    if not tracks:
        return AgentStates.empty(n)
    return AgentStates(
        ids=[f"t{i}" for i in range(len(tracks))], kind=[tr["kind"] for tr in tracks],
        center_xy=np.stack([tr["xy"] for tr in tracks], 1), heading=np.stack([tr["heading"] for tr in tracks], 1),
        velocity_xy=np.stack([tr["vel"] for tr in tracks], 1), length=[tr["length"] for tr in tracks],
        width=[tr["width"] for tr in tracks], present=np.stack([tr["present"] for tr in tracks], 1))


def episode(ego: EgoStates, tracks: list[dict] | None = None) -> EpisodeStates:
    return EpisodeStates(ego, agents_of(ego.n_frames, tracks or []), dt=DT)


def road(n_lanes: int = 3, **kw) -> LaneMap:
    """Lanes of 3.5 m along +x from x = -50 to 350; lane i centred at y = 3.5 i."""
    return LaneMap.straight_road(n_lanes=n_lanes, length=400.0, width=3.5, speed_limit=kw.pop("speed_limit", 15.0),
                                 x0=-50.0, **kw)


def prefix(states: EpisodeStates, n: int) -> EpisodeStates:
    """The first n frames of an episode."""
    a = states.agents
    agents = AgentStates(a.ids, a.kind, a.center_xy[:n], a.heading[:n], a.velocity_xy[:n], a.length, a.width,
                         a.present[:n])
    return EpisodeStates(states.ego.slice(n), agents, dt=states.dt)
