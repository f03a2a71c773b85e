"""Safety-aware choice among the fast planner's modes: its learned proposals, checked against what it sees.

The decoder proposes M trajectories with probabilities. Taking the most probable one (``"learned"``) trusts the
network's geometry to the decimetre; a planner trained by imitation on a few hundred episodes does not have that
precision where it matters most (a car pulling into the curb that stops askew in the ego's lane, a queue that
brakes). As learned nuPlan planners do after their network (GameFormer-Planner's refinement with collision costs,
PLUTO's rule-based post-processing of its candidates), ``"safe"`` checks the candidates against a kinematic
forecast of the agents *the fast planner sees* (within :data:`~.features.FAST_RANGE_M`; their current boxes moving
on along their velocity, braking ones to a stop; nothing privileged, no rule keyed to scenario types) and drives:

1. the most probable mode whose ego box stays clear of every forecast box over ``horizon_s``;
2. else the least braking of each mode's path with a constant-deceleration speed profile (``brake_decels``) that
   stays clear, most probable mode first;
3. else the candidate whose first contact comes latest (the strongest braking among ties).

Modes below ``min_prob`` are not candidates (the most probable always is). Agents behind the ego's rear bumper are
left out: a collision with them is theirs (nuPlan's at-fault rules), and braking for them would invite it. The
check is one vectorised separating-axis test over candidates x times x agents; its cost per frame is measured by
``bench/nuplan_planner_latency.py --mode-selection safe`` (against ``learned`` on the same frames).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..metrics.geometry import overlap_from_parts
from ..world.observation import Observation
from ..world.trajectory import Trajectory
from .features import FAST_RANGE_M

SELECTIONS = ("learned", "safe")
"""How the fast planner picks its trajectory among its modes (``FastSlowAdapter(mode_selection=...)``)."""


@dataclass(frozen=True)
class SafetyCheck:
    """Settings of the ``"safe"`` selection.

    Attributes:
        horizon_s: collisions are looked for up to this time ahead [s].
        dt_s: time step of the check [s] (0.25 s: at 15 m/s the ego moves 3.75 m, less than a car length).
        brake_decels: decelerations of the braked variants, mildest first [m/s^2].
        width_margin_m: added to the ego's width in the check [m] (clearance when passing).
        length_margin_m: added to the ego's length [m] (the tracker overshoots a braked stop by some decimetres).
        turn_lag_s: up to this time [s] the ego box is also tested at its current heading (the tracker turns it
            towards the trajectory's heading with a lag).
        min_prob: modes less probable than this are not candidates (the most probable one always is): the
            decoder's unlikely modes are not trained to be drivable, only to be far from the likely ones.
    """

    horizon_s: float = 3.0
    dt_s: float = 0.25
    brake_decels: tuple = (2.0, 4.0, 7.0)
    width_margin_m: float = 0.3
    length_margin_m: float = 1.0
    turn_lag_s: float = 1.0
    min_prob: float = 0.05

    def __post_init__(self):
        if not 0 < self.dt_s <= self.horizon_s <= 8.0:
            raise ValueError(f"SafetyCheck: need 0 < dt_s <= horizon_s <= 8 s, got dt_s={self.dt_s}, "
                             f"horizon_s={self.horizon_s}")
        decels = tuple(float(a) for a in self.brake_decels)
        if any(not a > 0 for a in decels) or list(decels) != sorted(decels):
            raise ValueError(f"SafetyCheck: brake_decels must be positive and ascending, got {self.brake_decels}")
        object.__setattr__(self, "brake_decels", decels)  # a YAML list arrives as a list: keep the frozen tuple
        if not 0 <= self.min_prob < 1:
            raise ValueError(f"SafetyCheck: min_prob must be in [0, 1), got {self.min_prob}")
        if self.width_margin_m < 0 or self.length_margin_m < 0:
            raise ValueError(f"SafetyCheck: margins must be >= 0, got width_margin_m={self.width_margin_m}, "
                             f"length_margin_m={self.length_margin_m}")


def _path_arclength(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


class _Path(NamedTuple):
    """A candidate as the check reads it (a :class:`Trajectory`'s arrays, without its validation per variant)."""

    time_s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray


def _braked(traj: Trajectory | _Path, speed: float, decel: float) -> _Path:
    t = np.asarray(traj.time_s, float)
    xy = np.asarray(traj.xy, float)
    s_nodes = _path_arclength(xy)
    if s_nodes[-1] < 1e-6:
        return _Path(t, xy, np.asarray(traj.heading, float))
    tb = np.minimum(t, speed / decel)
    s = np.minimum(s_nodes, speed * tb - 0.5 * decel * tb ** 2)
    keep = np.concatenate([[True], np.diff(s_nodes) > 1e-9])
    sk, xk = s_nodes[keep], xy[keep]
    heads = np.unwrap(np.asarray(traj.heading, float)[keep])
    return _Path(t, np.stack([np.interp(s, sk, xk[:, 0]), np.interp(s, sk, xk[:, 1])], -1), np.interp(s, sk, heads))


def braked(traj: Trajectory, speed: float, decel: float) -> Trajectory:
    """``traj``'s path driven with progress min(its own, braking at ``decel`` [m/s^2] from ``speed`` [m/s])."""
    return Trajectory(*_braked(traj, speed, decel), traj.scene)


def _visible_agents(obs: Observation) -> np.ndarray:
    """Indices of the agents within the fast range whose centre is not behind the ego's rear bumper."""
    a, e = obs.agents, obs.ego
    if a.n == 0:
        return np.zeros(0, int)
    rel = np.asarray(a.xy, float) - np.asarray(e.center_xy, float)[None]
    dist = np.linalg.norm(rel, axis=1)
    lon = rel @ np.array([np.cos(e.heading), np.sin(e.heading)])
    return np.flatnonzero((dist < FAST_RANGE_M) & (lon > -0.5 * e.length))


def _decelerations(obs: Observation, idx: np.ndarray, frame_s: float = 0.1) -> np.ndarray:
    """[M] each agent's current deceleration [m/s^2] (<= 0) from its last 0.8 s of history (0 where unknown).
    Speeds are 0.3 s position differences, 0.5 s apart; a braking car is forecast to stop, not to drive on."""
    a = obs.agents
    hist, valid = np.asarray(a.history_xy, float)[idx], np.asarray(a.history_valid, bool)[idx]
    if hist.shape[1] < 9:
        return np.zeros(len(idx))
    v_now = np.linalg.norm(hist[:, -1] - hist[:, -4], axis=1) / (3 * frame_s)
    v_then = np.linalg.norm(hist[:, -6] - hist[:, -9], axis=1) / (3 * frame_s)
    acc = (v_now - v_then) / (5 * frame_s)
    ok = valid[:, [-1, -4, -6, -9]].all(1)
    return np.where(ok, np.clip(acc, -8.0, 0.0), 0.0)


def _forecast(obs: Observation, idx: np.ndarray, times: np.ndarray) -> np.ndarray:
    """[K, M, 2] agent centres at ``times`` [s]: along their current velocity, braking agents to a stop."""
    a = obs.agents
    xy, vel = np.asarray(a.xy, float)[idx], np.asarray(a.velocity, float)[idx]
    speed = np.linalg.norm(vel, axis=1)
    direction = vel / np.maximum(speed, 1e-6)[:, None]
    dec = _decelerations(obs, idx)
    t_stop = np.where(dec < 0, speed / np.maximum(-dec, 1e-6), np.inf)
    t = np.minimum(times[:, None], t_stop[None])  # [K, M]
    travel = speed[None] * t + 0.5 * dec[None] * t ** 2
    return xy[None] + travel[..., None] * direction[None]


def first_contact(obs: Observation, candidates: list[Trajectory], check: SafetyCheck) -> np.ndarray:
    """[C] the first time [s] at which each candidate's ego box meets a forecast agent box (inf: never within
    ``check.horizon_s``). Agents keep their heading and size and move on along their velocity, at their current
    speed or, when braking, decelerating to a stop (:func:`_forecast`)."""
    n = len(candidates)
    idx = _visible_agents(obs)
    if n == 0 or len(idx) == 0:
        return np.full(n, np.inf)
    times = np.arange(1, int(round(check.horizon_s / check.dt_s)) + 1) * check.dt_s  # [K]; now is not checkable
    e, a = obs.ego, obs.agents
    rear = np.stack([np.stack([np.interp(times, c.time_s, c.xy[:, 0]), np.interp(times, c.time_s, c.xy[:, 1])], -1)
                     for c in candidates])  # [C, K, 2]
    head = np.stack([np.interp(times, c.time_s, np.unwrap(c.heading)) for c in candidates])  # [C, K]
    axy = _forecast(obs, idx, times)  # [K, M, 2]
    ah = np.asarray(a.heading, float)[idx]
    agent_parts = (np.cos(ah), np.sin(ah), 0.5 * np.asarray(a.length, float)[idx],
                   0.5 * np.asarray(a.width, float)[idx])
    ego_half = (0.5 * (e.length + check.length_margin_m), 0.5 * (e.width + check.width_margin_m))

    def hits(rear_xy, heading, agents_xy):  # [C, K', 2], [C, K'], [K', M, 2] -> [C, K', M]
        ca, sa = np.cos(heading), np.sin(heading)
        centre = rear_xy + e.rear_axle_to_center * np.stack([ca, sa], -1)
        dx = agents_xy[None, ..., 0] - centre[:, :, None, 0]
        dy = agents_xy[None, ..., 1] - centre[:, :, None, 1]
        return overlap_from_parts(dx, dy, ca[..., None], sa[..., None], *ego_half, *agent_parts)

    hit = hits(rear, head, axy)
    # the tracker turns the ego towards a trajectory's heading with some lag: over the first ``check.turn_lag_s``
    # the ego box is also tested at the current heading, so a candidate is not clear only by turning away in time
    lag = times <= check.turn_lag_s
    if lag.any():
        hit[:, lag] |= hits(rear[:, lag], np.full((n, int(lag.sum())), float(e.heading)), axy[lag])
    any_hit = hit.any(-1)  # [C, K]
    return np.where(any_hit.any(-1), times[np.argmax(any_hit, -1)], np.inf)


def candidate_modes(probs: np.ndarray, check: SafetyCheck) -> list[int]:
    """The modes that are candidates, most probable first: the most probable one and every other one with a
    probability of at least ``check.min_prob``."""
    probs = np.asarray(probs, float)
    order = [int(m) for m in np.argsort(-probs, kind="stable")]
    return order[:1] + [m for m in order[1:] if probs[m] >= check.min_prob]


def select_safe(obs: Observation, modes: Mapping[int, Trajectory] | Sequence[Trajectory], probs: np.ndarray,
                check: SafetyCheck) -> tuple[Trajectory, dict]:
    """The trajectory to drive (see the module docstring) and what was chosen: ``{"mode": m, "decel": a or 0.0,
    "clear": bool}``. ``modes`` holds at least the :func:`candidate_modes` (by mode index); braked variants are
    built and checked only when no candidate is clear at its own speed (most frames need one test)."""
    order = candidate_modes(probs, check)
    speed = float(obs.ego.speed)
    cands, keys, first = [], [], np.zeros(0)
    for decels in ((0.0,), tuple(check.brake_decels)):
        new = [(m, a) for a in decels for m in order]
        batch = [modes[m] if a == 0.0 else _braked(modes[m], speed, a) for m, a in new]
        cands += batch
        keys += new
        first = np.concatenate([first, first_contact(obs, batch, check)])
        if np.isinf(first).any():
            break
    clear = np.flatnonzero(np.isinf(first))
    if len(clear):
        i = int(clear[0])  # candidates are in preference order
    else:
        i = int(np.flatnonzero(first == first.max())[-1])  # the strongest braking among the latest contacts
    chosen = cands[i]
    if isinstance(chosen, _Path):
        chosen = Trajectory(*chosen, modes[keys[i][0]].scene)
    return chosen, {"mode": keys[i][0], "decel": keys[i][1], "clear": bool(len(clear))}
