"""Path and longitudinal helpers (pure numpy): route paths ahead of the ego, IDM rollouts along them, and
trajectories from them. Shared by the world's warm-up driver (:mod:`.idm`), the reference planners, the slow
planner and navsim_like's PDM-Closed."""

from __future__ import annotations

import math
from bisect import bisect_right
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

    def s_list(self) -> list:
        """``s`` as a list of floats (cached for these values): the scalar interpolations of the IDM read it."""
        key = _content(self.s)
        cache = self.__dict__.get("_s_list")
        if cache is None or cache[0] != key:
            cache = self._s_list = (key, np.asarray(self.s, np.float64).tolist())
        return cache[1]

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


_ROUTE_BASE: tuple | None = None  # (obs, length_m, ds, parts) of the last observation route_path sampled


def _route_base(obs, length_m: float, ds: float) -> tuple:
    """The parts of :func:`route_path` that do not depend on the target offset, for the last observation (its
    proposals share them): the ego's projection (s0, e0), the sample grid, the route's centreline, normals and
    speed limits there, and the straight continuation past the route's end."""
    global _ROUTE_BASE
    cached = _ROUTE_BASE  # read once: another thread may replace it
    if cached is not None and cached[0] is obs and cached[1] == (length_m, ds):
        return cached[2]
    rs, rxy, rh = obs.route_s, obs.route_xy, obs.route_heading
    s0, e0, _ = project(rxy, rs, obs.ego.rear_xy)
    s_rel = np.arange(0.0, length_m + ds, ds)
    s_abs = s0 + s_rel
    x = np.interp(s_abs, rs, rxy[:, 0])
    y = np.interp(s_abs, rs, rxy[:, 1])
    h = np.interp(s_abs, rs, rh)
    lim = np.interp(s_abs, rs, obs.route_speed_limit)
    nx, ny = -np.sin(h), np.cos(h)
    end = rs[-1]
    over = s_abs > end
    beyond = None
    if np.any(over):
        he = rh[-1]
        extra = s_abs[over] - end
        base = rxy[-1] + np.stack([np.cos(he) * extra, np.sin(he) * extra], -1)
        beyond = (base, np.array([-np.sin(he), np.cos(he)]))
    parts = (s0, e0, s_rel, x, y, lim, nx, ny, over, beyond)
    for a in parts[2:8]:
        a.setflags(write=False)
    _ROUTE_BASE = (obs, (length_m, ds), parts)
    return parts


def route_path(obs, target_offset: float = 0.0, blend_m: float | None = None, length_m: float = 200.0,
               ds: float = 1.0, hold_m: float = 0.0) -> Path:
    """The route centreline ahead, shifted from the ego's current lateral offset to ``target_offset`` [m, left +]
    over ``blend_m`` (default: 2.5 s of travel, 12..50 m), after holding the current offset for ``hold_m``."""
    s0, e0, s_rel, x, y, lim, nx, ny, over, beyond = _route_base(obs, length_m, ds)
    v = obs.ego.speed
    if blend_m is None:
        blend_m = float(np.clip(2.5 * v, 12.0, 50.0))
    off = e0 + (target_offset - e0) * smoothstep((s_rel - hold_m) / max(blend_m, 1e-3))
    xy = np.stack([x + off * nx, y + off * ny], -1)
    # beyond the end of the observed route keep straight
    if beyond is not None:
        base, normal = beyond
        xy[over] = base + off[over][:, None] * normal
    d = np.diff(xy, axis=0)
    seg = np.linalg.norm(d, axis=1)
    heading = np.unwrap(np.concatenate([np.arctan2(d[:, 1], d[:, 0]), [np.arctan2(d[-1, 1], d[-1, 0])]]))
    heading[0] = heading[1] if len(heading) > 1 else heading[0]
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = np.gradient(heading, s, edge_order=1) if len(s) > 2 else np.zeros_like(s)
    k = np.convolve(k, np.ones(5) / 5, mode="same")
    return Path(s, xy, heading, lim.copy(), k)


def route_offset(obs) -> float:
    """The ego's signed lateral offset from the route centreline [m, left +] (``project``'s, as ``route_path``)."""
    return _route_base(obs, 200.0, 1.0)[1]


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
    t = np.asarray(times)
    dts = (t[1:] - t[:-1]).tolist()
    s = [0.0] * n
    v = [0.0] * n
    v[0] = float(max(v0_speed, 0.0))
    ab2 = 2.0 * np.sqrt(cfg.accel * cfg.decel)
    accel, delta, jam, tgap = cfg.accel, cfg.delta, cfg.jam_gap, cfg.time_gap
    lo, hi = -cfg.hard_decel, cfg.accel * 1.5
    ps, lims = path.s_list(), np.asarray(path.speed_limit, np.float64).tolist()
    lead = [(np.asarray(s_l, np.float64).tolist(), np.asarray(v_l, np.float64).tolist()) for s_l, v_l in leaders]
    for k in range(n - 1):
        dt = dts[k]
        vk = v[k]
        sk = s[k]
        # the speed limit at the rear axle and 5 m ahead, 1 s of travel on (np.min of the two values)
        l0 = interp1((sk + 0.0) + vk * 1.0, ps, lims)
        l1 = interp1((sk + 5.0) + vk * 1.0, ps, lims)
        limit = l0 if l0 < l1 else l1 if l1 < l0 else float(np.min(np.array([l0, l1])))  # equal or NaN: numpy's
        desired = limit * speed_factor
        if cruise is not None:
            desired = min(desired, cruise)
        if lat_acc_max is not None:
            ahead = sk + np.linspace(0.0, max(10.0, 3.0 * vk), 8)
            kap = np.max(np.abs(np.interp(ahead, path.s, path.curvature)))
            if kap > 1e-4:
                desired = min(desired, np.sqrt(lat_acc_max / kap))
        desired = max(desired, 0.0)
        if desired < 0.1:
            a = -accel * (1.0 + vk)
        else:
            a = accel * (1.0 - (vk / desired) ** delta)
        best = None
        for s_l, v_l in lead:
            gap = s_l[k] - (sk + front_offset)
            if gap < -3.0:
                continue
            if best is None or gap < best[0]:
                best = (gap, v_l[k])
        if best is not None:  # _idm_advance, inlined
            gap, vl = best
            s_star = jam + vk * tgap + vk * (vk - vl) / ab2
            a -= accel * (max(s_star, 0.0) / max(gap, 0.1)) ** 2
        a = float(min(max(a, lo), hi))
        v1 = max(0.0, vk + a * dt)
        v[k + 1] = v1
        s[k + 1] = sk + 0.5 * (vk + v1) * dt
    return np.array(s, np.float64), np.array(v, np.float64)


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


def interp1(x: float, xp: list, fp: list) -> float:
    """``float(np.interp(x, xp, fp))`` for one float ``x`` and lists ``xp`` (non-decreasing), ``fp`` of floats,
    in Python floats with numpy's exact rules (``numpy/_core/src/multiarray/compiled_base.c``, ``arr_interp``):
    the index ``j`` with ``xp[j] <= x < xp[j + 1]`` (``bisect_right - 1``, as its binary search), ``fp[0]`` below
    the range, ``fp[-1]`` above it and at its last point, ``fp[j]`` on a grid point, else
    ``slope * (x - xp[j]) + fp[j]`` with ``slope = (fp[j+1] - fp[j]) / (xp[j+1] - xp[j])`` (retried from
    ``j + 1`` if that is NaN); NaN for a NaN ``x`` (one grid point: ``fp[0]``)."""
    n = len(xp)
    if n == 1:
        return fp[0]
    if x != x:
        return x
    if x > xp[-1]:
        return fp[-1]
    if x < xp[0]:
        return fp[0]
    j = bisect_right(xp, x) - 1
    if j == n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if r != r:
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if r != r and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


def idm_rollout_arrays(v0_speed: float, path: Path, lead_s: np.ndarray, lead_v: np.ndarray, cfg: IDMConfig,
                       speed_factor: float = 1.0, front_offset: float = 4.05, times: np.ndarray = TIMES,
                       lat_acc_max: float | None = None, stop_s: float | None = None):
    """Vectorised-over-leaders IDM along ``path``. ``lead_s`` / ``lead_v``: [M, K] rear-bumper arc length and
    speed of each obstacle at each time (``inf`` where it is not in the corridor). Returns (s [K], v [K]).

    Per step, in Python floats with the operations of the numpy formulation (bit-identical to it,
    ``tests/adapters/nuplan_like/test_geometry_exact.py``): the desired speed from the path's speed envelope
    (:func:`interp1`), the free-road acceleration, the nearest leader ahead (``gap = lead_s - (s + front_offset)``
    over the leaders with a finite arc length at that step, gaps <= -3 m ignored, the first of equal gaps), the
    stop line, then :func:`_idm_advance`'s interaction term, clip and integration."""
    n = len(times)
    t = np.asarray(times)
    dts = (t[1:] - t[:-1]).tolist()
    s = [0.0] * n
    v = [0.0] * n
    v[0] = float(max(v0_speed, 0.0))
    ab2 = 2.0 * np.sqrt(cfg.accel * cfg.decel)
    accel, delta, jam, tgap = cfg.accel, cfg.delta, cfg.jam_gap, cfg.time_gap
    lo, hi = -cfg.hard_decel, cfg.accel * 1.5
    ps = path.s_list()
    n_ps, ps_first, ps_last = len(ps), ps[0], ps[-1]
    env = _speed_envelope_list(path, speed_factor, lat_acc_max)
    has_leaders = lead_s.shape[0] > 0
    if has_leaders:
        bounds, cand_s, cand_v, cand_m = _leader_candidates(lead_s, lead_v, n)
    j = 0  # interpolation cursor: s never decreases
    for k in range(n - 1):
        dt = dts[k]
        vk = v[k]
        sk = s[k]
        # desired = interp1(sk, ps, env), the segment found from the last one
        if n_ps > 1 and ps_first <= sk <= ps_last:
            if not (j + 1 < n_ps and ps[j] <= sk < ps[j + 1]):
                j = bisect_right(ps, sk) - 1
            if j == n_ps - 1 or ps[j] == sk:
                desired = env[j]
            else:
                desired = (env[j + 1] - env[j]) / (ps[j + 1] - ps[j]) * (sk - ps[j]) + env[j]
                if desired != desired:
                    desired = interp1(sk, ps, env)  # numpy's retries
        else:
            desired = interp1(sk, ps, env)
        if desired < 0.1:
            a = -accel * (1.0 + vk)
        elif vk > desired:
            nxt = interp1(sk + max(vk * dt, 0.2), ps, env)
            a = max(-2.5, min(0.0, (nxt ** 2 - vk ** 2) / (2 * max(vk * dt, 0.2))) - 0.3 * (vk - desired))
        else:
            a = accel * (1.0 - (vk / desired) ** delta)
        gap = None
        if has_leaders:
            # candidates sorted by arc length: the first beyond -3 m has the smallest gap (rounding keeps the
            # order); of equal gaps the first leader wins (np.argmin)
            c = sk + front_offset
            end = bounds[k + 1]
            for i in range(bounds[k], end):
                g = cand_s[i] - c
                if g > -3.0:
                    bv, bm = cand_v[i], cand_m[i]
                    for i2 in range(i + 1, end):
                        if cand_s[i2] - c != g:
                            break
                        if cand_m[i2] < bm:
                            bv, bm = cand_v[i2], cand_m[i2]
                    if math.isfinite(g):
                        gap, vl = g, bv
                    break
        if stop_s is not None:
            gs = stop_s - (sk + front_offset)
            if gs > -3.0 and (gap is None or gs < gap):
                gap, vl = gs, 0.0
        if gap is not None:  # _idm_advance, inlined
            s_star = jam + vk * tgap + vk * (vk - vl) / ab2
            a -= accel * (max(s_star, 0.0) / max(gap, 0.1)) ** 2
        a = float(min(max(a, lo), hi))  # np.clip of a scalar (returns a unless strictly outside; NaN stays)
        v1 = max(0.0, vk + a * dt)
        v[k + 1] = v1
        s[k + 1] = sk + 0.5 * (vk + v1) * dt
    return np.array(s, np.float64), np.array(v, np.float64)


_LEADERS: tuple | None = None  # ((lead_s, lead_v, n) contents, candidates) of the last rollout: a frame's share them


def _content(a: np.ndarray) -> tuple:
    """A cache key for an array's values (dtype, shape, bytes): caches keyed by it survive in-place changes."""
    a = np.asarray(a)
    return a.dtype.str, a.shape, a.tobytes()


def _leader_candidates(lead_s: np.ndarray, lead_v: np.ndarray, n: int) -> tuple:
    """Per step k < n - 1 the leaders with a finite arc length, sorted by (arc length, leader index): (bounds,
    arc lengths, speeds, leader indices), step k's in ``[bounds[k], bounds[k + 1])``; cached for the last
    (lead_s, lead_v) values -- the speed factors of a path share them."""
    global _LEADERS
    key = (_content(lead_s), _content(lead_v), n)
    cached = _LEADERS  # read once: another thread may replace it
    if cached is not None and cached[0] == key:
        return cached[1]
    if lead_s.shape[1] < n - 1 or lead_v.shape[1] < n - 1:
        raise IndexError(f"leaders cover {lead_s.shape[1]} steps, the rollout needs {n - 1}")
    ls = np.asarray(lead_s[:, :n - 1], np.float64)
    mm, kk = np.nonzero(np.isfinite(ls))
    vals = ls[mm, kk]
    order = np.lexsort((mm, vals, kk))  # by step, then arc length, then leader
    kk, mm, vals = kk[order], mm[order], vals[order]
    out = (np.searchsorted(kk, np.arange(n)).tolist(), vals.tolist(),
           np.asarray(lead_v[mm, kk], np.float64).tolist(), mm.tolist())
    _LEADERS = (key, out)
    return out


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


def _envelope_cap(path: Path, speed_factor: float, lat_acc_max: float | None) -> np.ndarray:
    cap = path.speed_limit * speed_factor
    if lat_acc_max is not None:
        cap = np.minimum(cap, np.sqrt(lat_acc_max / np.maximum(np.abs(path.curvature), 1e-4)))
    return cap


def _speed_envelope_list(path: Path, speed_factor: float, lat_acc_max: float | None, decel: float = 1.5) -> list:
    """:func:`speed_envelope` as a list of floats, cached on the path (for its current s, limits and curvature)
    per (factor, lateral limit, decel)."""
    cache = path.__dict__.get("_env_cache")
    ident = (_content(path.s), _content(path.speed_limit), _content(path.curvature))
    if cache is None or cache[0] != ident:
        cache = path._env_cache = (ident, {})
    key = tuple(None if x is None else float(x).hex() for x in (speed_factor, lat_acc_max, decel))  # -0.0 != 0.0
    env = cache[1].get(key)
    if env is None:
        env = _backward_envelope(_envelope_cap(path, speed_factor, lat_acc_max), path.s, decel)
        cache[1][key] = env
    return env


def _backward_envelope(cap: np.ndarray, s: np.ndarray, decel: float) -> list:
    """``env[i] = min(cap[i], sqrt(env[i + 1] ** 2 + 2 * decel * ds[i]))`` from the end, in Python floats: the
    numpy-scalar loop's operations (``**`` is ``pow`` for both; ``sqrt`` is correctly rounded; a negative radicand
    gives NaN and an overflowing square inf, as numpy).

    Only the samples a braking chain can reach are computed: wherever every cap ahead, carried back to sample
    ``m`` at ``decel`` (``min_{j > m} cap[j]^2 + 2 decel (s[j] - s[m])``), exceeds ``cap[m]^2`` by a margin far
    above rounding (1e-9 relative + 1e-6 m^2/s^2), the loop would keep ``cap[m]`` there (its square root is
    larger), so ``env[m] = cap[m]`` is left as it is; the other samples are computed in the loop's order from
    the exact values after them."""
    if cap.dtype != np.float64 or np.asarray(s).dtype != np.float64:  # the loop rounds to those dtypes
        env = cap.copy()
        ds = np.diff(s)
        for i in range(len(env) - 2, -1, -1):
            env[i] = min(env[i], np.sqrt(env[i + 1] ** 2 + 2 * decel * ds[i]))
        return env.tolist()
    e = cap.tolist()
    n = len(e)
    if n < 2:
        return e
    ds_a = np.diff(s)
    ds = ds_a.tolist()
    c2 = 2 * decel
    if c2 > 0 and math.isfinite(c2) and np.isfinite(cap).all() and np.isfinite(s).all() and (ds_a >= 0).all():
        reach = np.minimum.accumulate((cap * cap + c2 * s)[::-1])[::-1]  # min over j >= m of cap_j^2 + c2 s_j
        keep = reach[1:] - c2 * s[:-1] >= cap[:-1] * cap[:-1] * (1.0 + 1e-9) + 1e-6
        todo = np.flatnonzero(~keep)[::-1].tolist()
    else:
        todo = range(n - 2, -1, -1)
    sqrt = math.sqrt
    for i in todo:
        try:
            r = e[i + 1] ** 2 + c2 * ds[i]
        except OverflowError:
            r = math.inf
        r = sqrt(r) if r >= 0.0 else math.nan
        cur = e[i]
        e[i] = r if r < cur else cur  # min(cur, r)
    return e


def speed_envelope(path: Path, speed_factor: float, lat_acc_max: float | None, decel: float = 1.5) -> np.ndarray:
    """[P] desired speed along the path: the speed limit x factor, capped by sqrt(a_lat / curvature), and
    lowered ahead of every cap so that it can be reached braking at ``decel`` [m/s^2]."""
    cap = _envelope_cap(path, speed_factor, lat_acc_max)
    return np.array(_backward_envelope(cap, path.s, decel), cap.dtype)
