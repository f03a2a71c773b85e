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

from ..metrics.geometry import oriented_boxes_overlap
from ..world.geometry import TIMES, IDMConfig, Path, idm_rollout_arrays, route_path, to_trajectory
from ..world.observation import project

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
        out = np.full_like(ls, np.inf)
        for j in range(k):
            out[:, j] = ls[:, j:j + w + 1].min(axis=1)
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
        k = K_SCORE
        rear, h = path.at(s[:k])
        d = np.stack([np.cos(h), np.sin(h)], -1)
        ctr = rear + ego.rear_axle_to_center * d
        coll = 1.0
        ttc = 1.0
        if ag.n:
            rel0 = ag.xy - ego.rear_xy[None]
            near = np.linalg.norm(rel0, axis=1) < 20.0 + 6.0 * max(ego.speed, 1.0)
            if near.any():
                ax, ah = fxy[near, :k], fheading[near, :k]
                al, aw, asp = ag.length[near], ag.width[near], speed[near]
                over = oriented_boxes_overlap(ctr[None], h[None], ego.length, ego.width, ax, ah, al[:, None],
                                              aw[:, None])  # [M, k]
                if over.any():
                    mi, ki = np.nonzero(over)
                    for m_, k_ in zip(mi, ki):
                        rel = ax[m_, k_] - rear[k_]
                        ang = abs((np.arctan2(rel[1], rel[0]) - h[k_] + np.pi) % (2 * np.pi) - np.pi)
                        if v[k_] <= 0.05 or ang > np.radians(150):
                            continue  # stopped ego / hit from behind: not at fault
                        coll = 0.0
                        break
                if coll > 0:
                    vel = np.stack([np.cos(ah), np.sin(ah)], -1) * asp[:, None, None]
                    for tau in (0.3, 0.6, 0.9):
                        ks = np.arange(0, k)
                        ec = ctr[ks] + (v[ks] * tau)[:, None] * d[ks]
                        ac = ax[:, ks] + vel[:, ks] * tau
                        ov = oriented_boxes_overlap(ec[None], h[ks][None], ego.length, ego.width, ac, ah[:, ks],
                                                    al[:, None], aw[:, None])
                        rel = ax[:, ks] - rear[ks][None]
                        ang = np.abs((np.arctan2(rel[..., 1], rel[..., 0]) - h[ks][None] + np.pi) % (2 * np.pi)
                                     - np.pi)
                        moving = (v[ks] > 0.05)[None]
                        if np.any(ov & (ang < np.radians(100)) & moving):
                            ttc = 0.0
                            break
        # drivable area: corners within the lanes (+0.3 m)
        ks = np.arange(0, k, 4)
        n_ = np.stack([-d[ks, 1], d[ks, 0]], -1)
        hl, hw = 0.5 * ego.length, 0.5 * ego.width
        corners = np.concatenate([ctr[ks] + hl * d[ks] + hw * n_, ctr[ks] + hl * d[ks] - hw * n_,
                                  ctr[ks] - hl * d[ks] + hw * n_, ctr[ks] - hl * d[ks] - hw * n_])
        dac = 1.0
        if lane_pts is not None:
            dist = np.sqrt(((corners[:, None, :] - lane_pts[None]) ** 2).sum(-1)) - lane_hw[None]
            if np.any(dist.min(axis=1) > 0.3 + 0.15):
                dac = 0.0
        # comfort and speed limit
        acc = np.diff(v[:k]) / DT2
        lat = v[:k] ** 2 * np.abs(np.interp(s[:k], path.s, path.curvature))
        comf = 1.0 if (acc.min(initial=0) > -4.0 and acc.max(initial=0) < 2.4 and lat.max() < 4.5) else 0.0
        lim = np.interp(s[:k], path.s, path.speed_limit)
        over = np.maximum(v[:k] - lim, 0.0).sum() * DT2
        slc = max(0.0, 1.0 - over / (2.23 * 4.0))
        prog = float(s[k - 1])
        return coll * dac, ttc, slc, comf, prog

    def plan(self, priv):
        obs = priv.observation
        ego = obs.ego
        ag = obs.agents
        fxy, fheading, speed = self._forecast(priv)
        _, e0, _ = project(obs.route_xy, obs.route_s, ego.rear_xy)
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
        scored = []
        for key, path, s, v in proposals:
            scored.append((key, path, s, v) + self._score(ego, path, s, v, ag, fxy, fheading, speed, lane_pts,
                                                          lane_hw, None))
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
