"""``expert``: a privileged PDM-Closed-style planner (Dauner et al. 2023), the reference of the progress metric.

Each frame it builds proposals = route-centreline paths (lateral offsets; for lane changes also "hold the
current lane for a while") x IDM speed factors x two anticipation modes, rolls each out for 8 s with an IDM
that treats every forecast agent occupying the path's corridor as an obstacle (optionally the earliest
occupancy within the next 2.5 s, i.e. yielding to crossing traffic), forecasts agents at constant velocity
(pedestrians by their scripted paths, lights by their known phases: privileged knowledge), scores the first
4 s with a fast approximation of the nuPlan metrics (at-fault collision, TTC, drivable area, progress,
comfort, speed limit; ``S = mult * (5 EP + 5 TTC + 4 SLC + 2 C) / 16``), and returns the best proposal.
"""

from __future__ import annotations

import numpy as np

from ..metrics.geometry import overlap_from_parts
from ..world.geometry import TIMES, IDMConfig, Path, idm_rollout_arrays, route_offset, route_path, to_trajectory

DT2 = 0.2
TIMES2 = np.round(np.arange(0, 41) * DT2, 6)  # internal grid: 0 .. 8 s at 0.2 s
K_SCORE = 21  # 4 s of the rollout are scored
LAT_ACC = 2.6
SPEED_FACTORS = (0.2, 0.4, 0.6, 0.8, 0.98)


class ExpertPlanner:
    name = "expert"
    privileged = True

    def __init__(self, config: IDMConfig | None = None, anticipation_s: float = 2.5, offsets=(0.8, -0.8)):
        self.config = config or IDMConfig(accel=1.6, decel=2.6, jam_gap=3.0, time_gap=1.3)
        self.anticipation_k = int(round(anticipation_s / 0.1))
        self.offsets = tuple(offsets)
        self._last = None
        self._near_cache = None  # the agents _score checks, per (ego, agents, forecasts): see _near_agents
        self._lane_cache = None  # the drivable-area lookup, per (lane_pts, lane_hw): see _lane_index
        self._score_memo = None  # the frame's proposal scores: see _memo

    def reset(self, scenario=None) -> None:
        self._last = None

    # -- forecasts ----------------------------------------------------------------------------------------------
    def _forecast(self, priv):
        ag = priv.observation.agents
        n = ag.n
        t = TIMES2
        xy = ag.xy[:, None, :] + ag.velocity[:, None, :] * t[None, :, None]  # [M, K, 2]
        heading = np.repeat(ag.heading[:, None], len(t), 1)
        xy = np.array(xy)
        for i, aid in enumerate(ag.ids):
            fut = priv.pedestrian_future.get(aid)
            if fut is not None:
                xy[i, 1:] = fut[1::2][: len(t) - 1]
        speed = np.linalg.norm(ag.velocity, axis=1) if n else np.zeros(0)
        return xy, heading, speed

    def _occupancy(self, path: Path, ego, ag, fxy, fheading, speed):
        """([M, K] rear-bumper arc length of each agent in the corridor (inf elsewhere), [M, K] its along-path
        speed) without and with anticipation, and whether any crossing agent occupies the corridor."""
        m, k = fxy.shape[:2]
        if m == 0:
            z = (np.zeros((0, k)), np.zeros((0, k)))
            return z, z, False
        near = np.linalg.norm(ag.xy - ego.rear_xy[None], axis=1) < 150.0
        lead_s = np.full((m, k), np.inf)
        lead_v = np.zeros((m, k))
        idx = np.flatnonzero(near)
        if idx.size == 0:
            return (lead_s, lead_v), (lead_s, lead_v), False
        pts = fxy[idx].reshape(-1, 2)
        s_a, lat = path.project_points(pts)
        s_a, lat = s_a.reshape(len(idx), k), lat.reshape(len(idx), k)
        half = 0.5 * (ego.width + ag.width[idx]) + 0.4
        inside = (np.abs(lat) < half[:, None]) & (s_a > 0.0) & (s_a < path.s[-1] - 1.0)
        h_path = np.interp(s_a, path.s, path.heading)
        dh = np.abs((fheading[idx] - h_path + np.pi) % (2 * np.pi) - np.pi)
        v_along = speed[idx, None] * np.cos(dh)
        crossing = dh > np.radians(35.0)
        ext = np.maximum(ag.length[idx], ag.width[idx])[:, None]
        rear = s_a - np.where(crossing, 0.5 * ext, 0.5 * ag.length[idx][:, None])
        ls = np.where(inside, rear, np.inf)
        lv = np.where(inside & ~crossing, np.maximum(v_along, 0.0), 0.0)
        plain = (lead_s.copy(), lead_v.copy())
        plain[0][idx], plain[1][idx] = ls, lv
        any_cross = bool((inside & crossing).any())
        # anticipation: a crossing agent sits at its conflict point from now until it has passed
        w = max(1, int(round(self.anticipation_k * 0.1 / DT2)))
        out = _window_min(ls, w)
        cross_agent = (inside & crossing).any(axis=1, keepdims=True)
        ls_c = np.where(cross_agent, out, ls)
        lv_c = np.where(cross_agent, 0.0, lv)
        lead_s[idx], lead_v[idx] = ls_c, lv_c
        return plain, (lead_s, lead_v), any_cross

    def _stop_line(self, priv, path: Path, ego) -> float | None:
        obs = priv.observation
        best = None
        for light in obs.lights:
            s_l, lat = path.project_points(light.stop_xy[None, :])
            if abs(lat[0]) > 2.0 or s_l[0] < -1.0 or s_l[0] > path.s[-1] - 1:
                continue
            s_stop = float(s_l[0])
            green_s, yellow_s, red_s, offset = priv.light_phases[light.light_id]
            cycle = green_s + yellow_s + red_s
            front = ego.rear_axle_to_center + 0.5 * ego.length
            dist = max(s_stop - front, 0.0)
            t_arr = dist / max(ego.speed, 2.0) + 0.5
            c = (priv.world_time_s + offset) % cycle
            c_arr = (priv.world_time_s + t_arr + offset) % cycle
            state, state_arr = _phase(c, green_s, yellow_s), _phase(c_arr, green_s, yellow_s)
            if state == "green" and state_arr == "green":
                continue
            if state != "red" and dist < ego.speed ** 2 / (2 * 3.0):
                continue  # too close to stop comfortably on yellow: go
            if state == "red" and c_arr < green_s and c_arr < c:
                pass  # red now but green on arrival: still approach slowly (stop line stays until green)
            best = s_stop if best is None else min(best, s_stop)
        return best

    # -- scoring --------------------------------------------------------------------------------------------------
    def _score(self, ego, path, s, v, ag, fxy, fheading, speed, lane_pts, lane_hw, progress_ref):
        """(collision x drivable multiplier, TTC, speed-limit compliance, comfort, progress) of one proposal
        (:meth:`_score_many` of that one)."""
        return self._score_many(ego, [(path, s, v)], ag, fxy, fheading, speed, lane_pts, lane_hw)[0]

    def _score_many(self, ego, proposals, ag, fxy, fheading, speed, lane_pts, lane_hw) -> list[tuple]:
        """:meth:`_score` of each (path, s, v) of ``proposals``, computed together.

        Every proposal gets exactly the numbers of scoring it alone with the straightforward code
        (``tests/adapters/nuplan_like/test_geometry_exact.py`` keeps it); the work is shared: the agents near the
        ego and their box parts are prepared once per frame (:meth:`_near_agents`), the overlap tests of all
        proposals (now and the three TTC projections) run as one separating-axis test on the agents that can touch
        some proposal's ego box (:func:`_may_touch`), the drivable-area corners of all proposals are looked up at
        once among the lane points within their reach (:class:`_LaneIndex`), and comfort and speed limits are
        computed per row of the stacked proposals. Only ``s`` and ``v`` up to ``K_SCORE`` are read: proposals that
        agree there (speed factors held back by the same leader, say) are scored once (:meth:`_memo`)."""
        k = K_SCORE
        memo = self._memo(ego, ag, fxy, fheading, speed, lane_pts, lane_hw)
        out: list = [None] * len(proposals)
        todo, first = [], {}
        for i, (path, s, v) in enumerate(proposals):
            key = (id(path), s.dtype.str, s[:k].tobytes(), v.dtype.str, v[:k].tobytes())
            hit = memo.get(key)
            if hit is not None and hit[0] is path:
                out[i] = hit[1]
            elif key in first:
                first[key].append(i)
            else:
                first[key] = [i]
                todo.append((key, path, s, v))
        if not todo:
            return out
        n = len(todo)
        paths = [t[1] for t in todo]
        S = np.stack([t[2][:k] for t in todo])  # [P, k]
        V = np.stack([t[3][:k] for t in todo])
        rear, h = np.zeros((n, k, 2)), np.zeros((n, k))
        lim, kap = np.zeros((n, k)), np.zeros((n, k))
        for path, rows in _by_path(paths):  # path lookups of all proposals on one path at once
            rear[rows], h[rows] = path.at(S[rows])
            kap[rows] = np.interp(S[rows], path.s, path.curvature)
            lim[rows] = np.interp(S[rows], path.s, path.speed_limit)
        ca, sa = np.cos(h), np.sin(h)
        d = np.stack([ca, sa], -1)
        ctr = rear + ego.rear_axle_to_center * d
        coll, ttc = np.ones(n), np.ones(n)
        if ag.n:
            near = self._near_agents(ego, ag, fxy, fheading, speed)
            if near is not None:
                coll, ttc = _collision_and_ttc(near, ego, rear, h, ca, sa, d, ctr, V)
        # drivable area: corners within the lanes (+0.3 m)
        ks = np.arange(0, k, 4)
        d_k = d[:, ks]
        n_ = np.stack([-d_k[..., 1], d_k[..., 0]], -1)
        hl, hw = 0.5 * ego.length, 0.5 * ego.width
        c_k, long_, lat_ = ctr[:, ks], hl * d_k, hw * n_
        front, back = c_k + long_, c_k - long_
        corners = np.concatenate([front + lat_, front - lat_, back + lat_, back - lat_], axis=1)  # [P, 24, 2]
        dac = np.ones(n)
        if lane_pts is not None:
            off = self._lane_index(lane_pts, lane_hw).corners_off(corners.reshape(-1, 2), 0.3 + 0.15)
            dac[off.reshape(n, -1).any(1)] = 0.0
        # comfort and speed limit (row by row: the reductions of each row are those of the row alone)
        acc = np.diff(V, axis=1) / DT2
        lat = V ** 2 * np.abs(kap)
        comf = (acc.min(axis=1, initial=0) > -4.0) & (acc.max(axis=1, initial=0) < 2.4) & (lat.max(axis=1) < 4.5)
        over = np.maximum(V - lim, 0.0).sum(axis=1) * DT2
        for j, (key, path, s, v) in enumerate(todo):
            slc = max(0.0, 1.0 - over[j] / (2.23 * 4.0))
            res = (float(coll[j]) * float(dac[j]), float(ttc[j]), slc, 1.0 if comf[j] else 0.0, float(s[k - 1]))
            memo[key] = (path, res)
            for i in first[key]:
                out[i] = res
        return out

    def _memo(self, *context) -> dict:
        """The scores of the proposals of one frame (the last context: ego, agents, forecasts, lanes)."""
        cached = self._score_memo
        if cached is not None and len(cached[0]) == len(context) and all(a is b for a, b in zip(cached[0], context)):
            return cached[1]
        self._score_memo = (context, {})
        return self._score_memo[1]

    def _near_agents(self, ego, ag, fxy, fheading, speed):
        """The agents near the ego that :meth:`_score` checks (``None`` if none), with their box parts; computed
        once per (ego, agents, forecasts) -- the proposals of a frame share them."""
        key = (ego, ag, fxy, fheading, speed)
        cached = self._near_cache
        if cached is not None and all(a is b for a, b in zip(cached[0], key)):
            return cached[1]
        rel0 = ag.xy - ego.rear_xy[None]
        near = np.linalg.norm(rel0, axis=1) < 20.0 + 6.0 * max(ego.speed, 1.0)
        out = _NearAgents(fxy[near, :K_SCORE], fheading[near, :K_SCORE], ag.length[near], ag.width[near],
                          speed[near]) if near.any() else None
        self._near_cache = (key, out)
        return out

    def _lane_index(self, lane_pts, lane_hw):
        cached = self._lane_cache
        if cached is not None and cached[0] is lane_pts and cached[1] is lane_hw:
            return cached[2]
        out = _LaneIndex(lane_pts, lane_hw)
        self._lane_cache = (lane_pts, lane_hw, out)
        return out

    def plan(self, priv):
        obs = priv.observation
        ego = obs.ego
        ag = obs.agents
        fxy, fheading, speed = self._forecast(priv)
        e0 = route_offset(obs)
        # lanes near the ego for the drivable-area check
        pts, hw = [], []
        for lane in obs.lanes:
            dd = np.linalg.norm(lane.xy - ego.rear_xy[None], axis=1)
            sel = dd < 30.0 + 4.5 * ego.speed
            if sel.any():
                pts.append(lane.xy[sel])
                hw.append(np.full(int(sel.sum()), 0.5 * lane.width))
        lane_pts = np.concatenate(pts) if pts else None
        lane_hw = np.concatenate(hw) if hw else None
        paths = [("c", route_path(obs, 0.0))]
        if abs(e0) > 1.0:  # off the route lane (lane change pending): also hold the current lane
            paths.append(("h30", route_path(obs, 0.0, hold_m=25.0)))
            paths.append(("hold", route_path(obs, e0, blend_m=1.0)))
        for off in self.offsets:
            paths.append((f"o{off:+.1f}", route_path(obs, off)))
        front = ego.rear_axle_to_center + 0.5 * ego.length
        proposals = []
        for pname, path in paths:
            stop_s = self._stop_line(priv, path, ego)
            factors = SPEED_FACTORS if pname == "c" else (0.6, 0.98) if pname != "h30" else (0.98,)
            plain, antic, any_cross = self._occupancy(path, ego, ag, fxy, fheading, speed)
            modes = [(False, plain)] + ([(True, antic)] if any_cross and pname == "c" else [])
            for anticipate, (lead_s, lead_v) in modes:
                for f in factors:
                    s, v = idm_rollout_arrays(ego.speed, path, lead_s, lead_v, self.config, speed_factor=f,
                                              front_offset=front, lat_acc_max=LAT_ACC, stop_s=stop_s,
                                              times=TIMES2)
                    proposals.append(((pname, f, anticipate), path, s, v))
        scores = self._score_many(ego, [(path, s, v) for _, path, s, v in proposals], ag, fxy, fheading, speed,
                                  lane_pts, lane_hw)
        scored = [prop + sc for prop, sc in zip(proposals, scores)]
        safe_prog = [r[-1] for r in scored if r[4] > 0]
        ref = max(max(safe_prog) if safe_prog else 0.0, 1.0)
        best, best_val = None, -np.inf
        for key, path, s, v, mult, ttc, slc, comf, prog in scored:
            ep = min(1.0, max(prog, 0.0) / ref)
            val = mult * (5 * ep + 5 * ttc + 4 * slc + 2 * comf) / 16.0
            val += 1e-3 * (key == self._last) + 1e-4 * (key[0] == "c") - 1e-4 * key[2] + 1e-5 * key[1]
            if val > best_val:
                best, best_val = (key, path, s), val
        key, path, s = best
        self._last = key
        return to_trajectory(path, np.interp(TIMES, TIMES2, s), obs.scene_id)


def _phase(c: float, green_s: float, yellow_s: float) -> str:
    if c < green_s:
        return "green"
    if c < green_s + yellow_s:
        return "yellow"
    return "red"


TTC_TAUS = np.array([0.3, 0.6, 0.9])  # [s] the TTC projections


class _NearAgents:
    """The near agents' first ``K_SCORE`` forecast steps and the parts of their boxes the overlap tests use
    (exactly the values :func:`~asscg.adapters.nuplan_like.metrics.geometry.oriented_boxes_overlap` computes),
    with their centres moved on by each TTC projection."""

    def __init__(self, ax, ah, al, aw, asp):
        self.ax, self.ah = ax, ah
        self.cb, self.sb = np.cos(ah), np.sin(ah)
        self.lb, self.wb = np.asarray(al[:, None], float) / 2, np.asarray(aw[:, None], float) / 2
        vel = np.stack([self.cb, self.sb], -1) * asp[:, None, None]
        self.ahead = ax[None] + vel[None] * TTC_TAUS[:, None, None, None]  # [3, M, K, 2]
        # agents whose box parts are all finite may be left out of a test when far (see _may_touch)
        self.finite = (np.isfinite(self.cb).all(1) & np.isfinite(self.sb).all(1) & np.isfinite(self.lb[:, 0])
                       & np.isfinite(self.wb[:, 0]))
        self.radius = np.sqrt(self.lb[:, 0] ** 2 + self.wb[:, 0] ** 2)  # half diagonals


def _collision_and_ttc(near: _NearAgents, ego, rear, h, ca, sa, d, ctr, v) -> tuple[np.ndarray, np.ndarray]:
    """The at-fault collision and TTC terms (0 or 1 each, [P]) of ``_score`` for P proposals: ego boxes at
    ``ctr`` [P, K, 2] (headings ``h``, their cosines ``ca`` and sines ``sa``, directions ``d``; rear axles
    ``rear``; speeds ``v`` [P, K]).

    The four overlap tests of every proposal (now, and each TTC projection) run as one separating-axis test over
    [P, 4, M', K], on the agents that can touch the ego box of some proposal in at least one of them
    (:func:`_may_touch`; testing more agents than needed changes no result); the decisions are those of testing
    every agent, one test after the other (the TTC loop stops at the first projection with a hit: the term is 0
    iff some projection has one)."""
    n = len(ctr)
    coll, ttc = np.ones(n), np.ones(n)
    la, wa = np.asarray(ego.length, float) / 2, np.asarray(ego.width, float) / 2
    ec = ctr[:, None] + (v[:, None, :] * TTC_TAUS[None, :, None])[..., None] * d[:, None]  # [P, 3, K, 2]
    dxy = np.concatenate([(near.ax[None] - ctr[:, None])[:, None], near.ahead[None] - ec[:, :, None]],
                         axis=1)  # [P, 4, M, K, 2] agent - ego
    if np.isfinite(ca).all() and np.isfinite(sa).all() and np.isfinite(la) and np.isfinite(wa):
        rows = _may_touch(dxy.reshape((-1,) + dxy.shape[2:]), near, max(float(la), float(wa)))
        if rows.size == 0:
            return coll, ttc
        dxy = dxy[:, :, rows]
    else:
        rows = slice(None)
    ov = overlap_from_parts(dxy[..., 0], dxy[..., 1], ca[:, None, None], sa[:, None, None], la, wa,
                            near.cb[rows], near.sb[rows], near.lb[rows], near.wb[rows])  # [P, 4, M', K]
    ax = near.ax[rows]
    now = ov[:, 0].any(axis=(1, 2))
    hit = ov[:, 1:].any(axis=1) & (v > 0.05)[:, None, :]  # [P, M', K]
    for p in np.flatnonzero(now | hit.any(axis=(1, 2))).tolist():
        if now[p]:
            mi, ki = np.nonzero(ov[p, 0])
            for m_, k_ in zip(mi, ki):
                rel = ax[m_, k_] - rear[p, k_]
                ang = abs((np.arctan2(rel[1], rel[0]) - h[p, k_] + np.pi) % (2 * np.pi) - np.pi)
                if v[p, k_] <= 0.05 or ang > np.radians(150):
                    continue  # stopped ego / hit from behind: not at fault
                coll[p] = 0.0
                break
            if coll[p] == 0.0:
                continue  # no TTC term once at fault
        if hit[p].any():
            mi, ki = np.nonzero(hit[p])
            rel = ax[mi, ki] - rear[p, ki]
            ang = np.abs((np.arctan2(rel[..., 1], rel[..., 0]) - h[p, ki] + np.pi) % (2 * np.pi) - np.pi)
            if np.any(ang < np.radians(100)):
                ttc[p] = 0.0
    return coll, ttc


def _may_touch(dxy: np.ndarray, near: _NearAgents, reach: float) -> np.ndarray:
    """Indices of the agents whose box can overlap the ego box in some test at some step, given the centre
    offsets ``dxy`` [T, M, K, 2] (agent - ego) and the ego's larger half extent ``reach``.

    An agent is left out only if in every test at every step its centre is farther than ``sqrt(2) * (reach +
    half diagonal) + 1 cm`` from the ego centre, with finite offsets and box parts: then along one of the ego's
    two axes the centre offset exceeds the ego's half extent plus the agent's largest projected half extent
    (|d . u| or |d . v| >= |d| / sqrt(2)), with a margin far above rounding, so the separating-axis test says
    "apart" there. Agents with NaN or inf anywhere are always tested (the test's NaN comparisons decide)."""
    d2 = dxy[..., 0] ** 2 + dxy[..., 1] ** 2
    thr = np.sqrt(2.0) * (reach + near.radius) + 0.01
    far = ((d2 > (thr * thr)[:, None]) & (d2 < np.inf)).all(axis=(0, 2)) & near.finite
    return np.flatnonzero(~far)


class _LaneIndex:
    """Drivable-area lookup: is some corner farther than ``margin`` outside every lane (centreline distance minus
    half width), computed from the lane points within reach of each corner only.

    A lane point farther from a corner than ``max half width + margin + 1 mm`` passes ``dist - hw > margin`` for
    sure, so leaving it out changes no decision; the points within reach are tested with the original formula.
    Non-finite inputs fall back to testing every point."""

    def __init__(self, lane_pts, lane_hw):
        self.pts, self.hw = lane_pts, lane_hw
        self.finite = bool(np.isfinite(lane_pts).all() and np.isfinite(lane_hw).all()) and len(lane_pts) > 0
        self._tree = None
        self.hw_max = float(np.max(lane_hw)) if self.finite else 0.0

    def corners_off(self, corners: np.ndarray, margin: float) -> np.ndarray:
        """[N] whether each corner [N, 2] is farther than ``margin`` outside every lane: the original
        ``(sqrt(|corner - pts|^2) - hw).min(axis=1) > margin``, decided from the lane points within reach."""
        if not (self.finite and np.isfinite(corners).all()):
            dist = np.sqrt(((corners[:, None, :] - self.pts[None]) ** 2).sum(-1)) - self.hw[None]
            return dist.min(axis=1) > margin
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.pts)
        reach = self.hw_max + margin + 1e-3
        d_near, j_near = self._tree.query(corners)
        off = d_near > reach  # no lane point within reach
        # the nearest lane point is usually a witness that the corner is inside
        dist = np.sqrt(((corners - self.pts[np.minimum(j_near, len(self.pts) - 1)]) ** 2).sum(-1)) \
            - self.hw[np.minimum(j_near, len(self.pts) - 1)]
        rest = np.flatnonzero(~off & (dist > margin))
        if rest.size:
            found = self._tree.query_ball_point(corners[rest], reach)
            lens = np.fromiter((len(f) for f in found), np.intp, len(found))
            inside = np.zeros(len(corners), bool)
            if lens.sum():
                idx = np.concatenate([f for f in found if len(f)]).astype(np.intp)
                cid = np.repeat(rest, lens)
                dist = np.sqrt(((corners[cid] - self.pts[idx]) ** 2).sum(-1)) - self.hw[idx]
                inside[cid[~(dist > margin)]] = True
            off[rest] = ~inside[rest]
        return off

    def off_lanes(self, corners: np.ndarray, margin: float) -> bool:
        """Whether some corner is off every lane (:meth:`corners_off`)."""
        return bool(self.corners_off(corners, margin).any())


def _by_path(paths: list) -> list[tuple]:
    """(path, indices) of the proposals on each distinct path object, in order of first appearance."""
    groups: dict = {}
    for i, p in enumerate(paths):
        groups.setdefault(id(p), (p, []))[1].append(i)
    return [(p, np.asarray(rows)) for p, rows in groups.values()]


def _window_min(ls: np.ndarray, w: int) -> np.ndarray:
    """``out[:, j] = ls[:, j:j + w + 1].min(axis=1)``: the minimum over a forward window (the min of the values
    there whatever the order: NaN propagates either way; a zero, whose sign the order could pick, takes the
    per-column loop)."""
    m, k = ls.shape
    if (ls == 0).any():
        out = np.full_like(ls, np.inf)
        for j in range(k):
            out[:, j] = ls[:, j:j + w + 1].min(axis=1)
        return out
    out = ls.copy()
    for dl in range(1, min(w, k - 1) + 1):
        np.minimum(out[:, :k - dl], ls[:, dl:], out=out[:, :k - dl])
    return out
