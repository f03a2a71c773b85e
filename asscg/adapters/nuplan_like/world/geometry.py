"""Path and longitudinal helpers (pure numpy): route paths ahead of the ego, IDM rollouts along them, and
trajectories from them. Shared by the world's warm-up driver (:mod:`.idm`), the reference planners, the slow
planner and navsim_like's PDM-Closed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .observation import project
from .trajectory import Trajectory

DT = 0.1
TIMES = np.round(np.arange(0, 81) * DT, 6)  # 0 .. 8 s


@dataclass
class Path:
    """A rear-axle path ahead of the ego: samples at ``s`` [m] (s = 0 at the ego), with speed limits."""

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    speed_limit: np.ndarray
    curvature: np.ndarray

    def at(self, s_query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s_query = np.clip(s_query, self.s[0], self.s[-1])
        x = np.interp(s_query, self.s, self.xy[:, 0])
        y = np.interp(s_query, self.s, self.xy[:, 1])
        h = np.interp(s_query, self.s, self.heading)
        return np.stack([x, y], -1), h

    def project_points(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s [N], lateral [N]) of points, by nearest sample (1 m spacing) refined on its segment."""
        if len(pts) == 0:
            return np.zeros(0), np.zeros(0)
        tree = getattr(self, "_tree", None)
        if tree is None:
            from scipy.spatial import cKDTree

            tree = self._tree = cKDTree(self.xy)
        _, i = tree.query(pts)
        h = self.heading[i]
        t = np.stack([np.cos(h), np.sin(h)], -1)
        rel = pts - self.xy[i]
        s = self.s[i] + (rel * t).sum(-1)
        lat = t[:, 0] * rel[:, 1] - t[:, 1] * rel[:, 0]
        return s, lat


def smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def route_path(obs, target_offset: float = 0.0, blend_m: float | None = None, length_m: float = 200.0,
               ds: float = 1.0, hold_m: float = 0.0) -> Path:
    """The route centreline ahead, shifted from the ego's current lateral offset to ``target_offset`` [m, left +]
    over ``blend_m`` (default: 2.5 s of travel, 12..50 m), after holding the current offset for ``hold_m``."""
    rs, rxy, rh = obs.route_s, obs.route_xy, obs.route_heading
    s0, e0, _ = project(rxy, rs, obs.ego.rear_xy)
    v = obs.ego.speed
    if blend_m is None:
        blend_m = float(np.clip(2.5 * v, 12.0, 50.0))
    s_rel = np.arange(0.0, length_m + ds, ds)
    s_abs = s0 + s_rel
    x = np.interp(s_abs, rs, rxy[:, 0])
    y = np.interp(s_abs, rs, rxy[:, 1])
    h = np.interp(s_abs, rs, rh)
    lim = np.interp(s_abs, rs, obs.route_speed_limit)
    off = e0 + (target_offset - e0) * smoothstep((s_rel - hold_m) / max(blend_m, 1e-3))
    nx, ny = -np.sin(h), np.cos(h)
    xy = np.stack([x + off * nx, y + off * ny], -1)
    # beyond the end of the observed route keep straight
    end = rs[-1]
    over = s_abs > end
    if np.any(over):
        he = rh[-1]
        extra = s_abs[over] - end
        base = rxy[-1] + np.stack([np.cos(he) * extra, np.sin(he) * extra], -1)
        xy[over] = base + off[over][:, None] * np.array([-np.sin(he), np.cos(he)])
    d = np.diff(xy, axis=0)
    seg = np.linalg.norm(d, axis=1)
    heading = np.unwrap(np.concatenate([np.arctan2(d[:, 1], d[:, 0]), [np.arctan2(d[-1, 1], d[-1, 0])]]))
    heading[0] = heading[1] if len(heading) > 1 else heading[0]
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = np.gradient(heading, s, edge_order=1) if len(s) > 2 else np.zeros_like(s)
    k = np.convolve(k, np.ones(5) / 5, mode="same")
    return Path(s, xy, heading, lim, k)


def cv_leader_profile(s_a: float, v_a: float, times: np.ndarray) -> np.ndarray:
    return s_a + max(v_a, 0.0) * times


@dataclass
class IDMConfig:
    accel: float = 1.5
    decel: float = 2.5
    jam_gap: float = 2.5
    time_gap: float = 1.4
    delta: float = 4.0
    hard_decel: float = 6.0


def idm_rollout(v0_speed: float, path: Path, leaders: list, cfg: IDMConfig, speed_factor: float = 1.0,
                front_offset: float = 4.05, times: np.ndarray = TIMES, cruise: float | None = None,
                lat_acc_max: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Simulate IDM along ``path``: returns (s [K], v [K]) at ``times``.

    ``leaders``: list of (s_rear_bumper_at_t [K] array, v_at_t [K] array) of obstacles ahead along the path,
    already expressed as the obstacle's rear bumper arc length. ``front_offset``: rear axle to front bumper [m].
    ``lat_acc_max``: cap the desired speed by sqrt(a_lat / curvature) ahead (curve-aware).
    """
    n = len(times)
    s = np.zeros(n)
    v = np.zeros(n)
    v[0] = max(v0_speed, 0.0)
    ab2 = 2.0 * np.sqrt(cfg.accel * cfg.decel)
    for k in range(n - 1):
        dt = times[k + 1] - times[k]
        look = s[k] + np.array([0.0, 5.0, 10.0, 15.0, 20.0]) + v[k] * 1.0
        limit = float(np.min(np.interp(look[:2], path.s, path.speed_limit)))
        desired = limit * speed_factor
        if cruise is not None:
            desired = min(desired, cruise)
        if lat_acc_max is not None:
            ahead = s[k] + np.linspace(0.0, max(10.0, 3.0 * v[k]), 8)
            kap = np.max(np.abs(np.interp(ahead, path.s, path.curvature)))
            if kap > 1e-4:
                desired = min(desired, np.sqrt(lat_acc_max / kap))
        desired = max(desired, 0.0)
        vk = v[k]
        if desired < 0.1:
            a = -cfg.accel * (1.0 + vk)
        else:
            a = cfg.accel * (1.0 - (vk / desired) ** cfg.delta)
        best = None
        for s_l, v_l in leaders:
            gap = s_l[k] - (s[k] + front_offset)
            if gap < -3.0:
                continue
            if best is None or gap < best[0]:
                best = (gap, v_l[k])
        _idm_advance(cfg, s, v, k, a, best, ab2, dt)
    return s, v


def _idm_advance(cfg: IDMConfig, s: np.ndarray, v: np.ndarray, k: int, a_free: float, leader, ab2: float,
                 dt: float) -> None:
    """IDM interaction term for ``leader`` = (gap [m], leader speed [m/s]) or None, then one integration step."""
    vk, a = v[k], a_free
    if leader is not None:
        gap, vl = leader
        s_star = cfg.jam_gap + vk * cfg.time_gap + vk * (vk - vl) / ab2
        a -= cfg.accel * (max(s_star, 0.0) / max(gap, 0.1)) ** 2
    a = float(np.clip(a, -cfg.hard_decel, cfg.accel * 1.5))
    v[k + 1] = max(0.0, vk + a * dt)
    s[k + 1] = s[k] + 0.5 * (vk + v[k + 1]) * dt


def to_trajectory(path: Path, s: np.ndarray, scene: str, times: np.ndarray = TIMES) -> Trajectory:
    xy, h = path.at(s)
    return Trajectory(times, xy, h, scene)


def stop_line_obstacles(obs, path: Path, times: np.ndarray, ego_speed: float, decel_ok: float = 3.0) -> list:
    """Red (and stoppable yellow) stop lines on the path as static leaders."""
    out = []
    for light in obs.lights:
        if light.state == "green":
            continue
        s_l, lat = path.project_points(light.stop_xy[None, :])
        if abs(lat[0]) > 2.0 or s_l[0] < 0.0 or s_l[0] > path.s[-1] - 1:
            continue
        s_stop = float(s_l[0])
        if light.state == "yellow":
            need = ego_speed ** 2 / (2 * max(s_stop - 4.0, 0.5))
            if need > decel_ok:
                continue  # too late to stop comfortably: go
        out.append((np.full(len(times), s_stop), np.zeros(len(times))))
    return out


def idm_rollout_arrays(v0_speed: float, path: Path, lead_s: np.ndarray, lead_v: np.ndarray, cfg: IDMConfig,
                       speed_factor: float = 1.0, front_offset: float = 4.05, times: np.ndarray = TIMES,
                       lat_acc_max: float | None = None, stop_s: float | None = None):
    """Vectorised-over-leaders IDM along ``path``. ``lead_s`` / ``lead_v``: [M, K] rear-bumper arc length and
    speed of each obstacle at each time (``inf`` where it is not in the corridor). Returns (s [K], v [K])."""
    n = len(times)
    s = np.zeros(n)
    v = np.zeros(n)
    v[0] = max(v0_speed, 0.0)
    ab2 = 2.0 * np.sqrt(cfg.accel * cfg.decel)
    v_env = speed_envelope(path, speed_factor, lat_acc_max)
    has_leaders = lead_s.shape[0] > 0
    for k in range(n - 1):
        dt = times[k + 1] - times[k]
        vk = v[k]
        desired = float(np.interp(s[k], path.s, v_env))
        if desired < 0.1:
            a = -cfg.accel * (1.0 + vk)
        elif vk > desired:
            nxt = float(np.interp(s[k] + max(vk * dt, 0.2), path.s, v_env))
            a = max(-2.5, min(0.0, (nxt ** 2 - vk ** 2) / (2 * max(vk * dt, 0.2))) - 0.3 * (vk - desired))
        else:
            a = cfg.accel * (1.0 - (vk / desired) ** cfg.delta)
        gap = None
        if has_leaders:
            g = lead_s[:, k] - (s[k] + front_offset)
            g = np.where(g > -3.0, g, np.inf)
            j = int(np.argmin(g))
            if np.isfinite(g[j]):
                gap, vl = float(g[j]), float(lead_v[j, k])
        if stop_s is not None:
            gs = stop_s - (s[k] + front_offset)
            if gs > -3.0 and (gap is None or gs < gap):
                gap, vl = gs, 0.0
        _idm_advance(cfg, s, v, k, a, None if gap is None else (gap, vl), ab2, dt)
    return s, v


def current_lane_path(obs, length_m: float = 200.0) -> Path | None:
    """The centreline of the lane the ego is in (best distance + heading match), chained through its first
    successors, as a :class:`Path` from the ego's projection; ``None`` if no lane is near."""
    ego = obs.ego
    lanes = {lane.lane_id: lane for lane in obs.lanes}
    best, best_cost = None, np.inf
    for lane in obs.lanes:
        d = np.linalg.norm(lane.xy - ego.rear_xy[None], axis=1)
        i = int(np.argmin(d))
        dh = abs((lane.heading[i] - ego.heading + np.pi) % (2 * np.pi) - np.pi)
        cost = d[i] + 5.0 * dh
        if cost < best_cost:
            best, best_cost = lane, cost
    if best is None or best_cost > 4.0:
        return None
    pts = [best.xy]
    cur, total = best, float(np.linalg.norm(np.diff(best.xy, axis=0), axis=1).sum())
    while total < length_m + 50 and cur.successors and cur.successors[0] in lanes:
        cur = lanes[cur.successors[0]]
        pts.append(cur.xy[1:])
        total += float(np.linalg.norm(np.diff(cur.xy, axis=0), axis=1).sum())
    xy = np.concatenate(pts)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    xy = xy[keep]
    s_full = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    h = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    s0, _, _ = project(xy, s_full, ego.rear_xy)
    s_q = s0 + np.arange(0.0, length_m + 1.0, 1.0)
    x = np.interp(s_q, s_full, xy[:, 0])
    y = np.interp(s_q, s_full, xy[:, 1])
    hq = np.interp(s_q, s_full, h)
    lim = np.full(len(s_q), best.speed_limit)
    k = np.convolve(np.gradient(hq), np.ones(5) / 5, mode="same")
    return Path(s_q - s0, np.stack([x, y], -1), hq, lim, k)


def speed_envelope(path: Path, speed_factor: float, lat_acc_max: float | None, decel: float = 1.5) -> np.ndarray:
    """[P] desired speed along the path: the speed limit x factor, capped by sqrt(a_lat / curvature), and
    lowered ahead of every cap so that it can be reached braking at ``decel`` [m/s^2]."""
    cap = path.speed_limit * speed_factor
    if lat_acc_max is not None:
        cap = np.minimum(cap, np.sqrt(lat_acc_max / np.maximum(np.abs(path.curvature), 1e-4)))
    env = cap.copy()
    ds = np.diff(path.s)
    for i in range(len(env) - 2, -1, -1):
        env[i] = min(env[i], np.sqrt(env[i + 1] ** 2 + 2 * decel * ds[i]))
    return env
