"""The optimised IDM / scoring helpers are bit-identical to the straightforward numpy versions they replace.

The references below are the original implementations, kept verbatim; the optimised ones must return exactly
the same floats (``==`` on every element, same NaN positions and signs of zero) on random inputs, including
points exactly on grid points, outside the range, ties between leaders and NaN/inf. Expert-rollout caches and
committed figures depend on this (``bench/nuplan_exactness.py`` checks whole episodes).
"""

import math

import numpy as np
import pytest

from asscg.adapters.nuplan_like.world import geometry as geo
from asscg.adapters.nuplan_like.world.geometry import IDMConfig, Path


def same(a, b) -> bool:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


# -- references (the original code) ------------------------------------------------------------------------------
def ref_speed_envelope(path, speed_factor, lat_acc_max, decel=1.5):
    cap = path.speed_limit * speed_factor
    if lat_acc_max is not None:
        cap = np.minimum(cap, np.sqrt(lat_acc_max / np.maximum(np.abs(path.curvature), 1e-4)))
    env = cap.copy()
    ds = np.diff(path.s)
    for i in range(len(env) - 2, -1, -1):
        env[i] = min(env[i], np.sqrt(env[i + 1] ** 2 + 2 * decel * ds[i]))
    return env


def ref_idm_advance(cfg, s, v, k, a_free, leader, ab2, dt):
    vk, a = v[k], a_free
    if leader is not None:
        gap, vl = leader
        s_star = cfg.jam_gap + vk * cfg.time_gap + vk * (vk - vl) / ab2
        a -= cfg.accel * (max(s_star, 0.0) / max(gap, 0.1)) ** 2
    a = float(np.clip(a, -cfg.hard_decel, cfg.accel * 1.5))
    v[k + 1] = max(0.0, vk + a * dt)
    s[k + 1] = s[k] + 0.5 * (vk + v[k + 1]) * dt


def ref_idm_rollout_arrays(v0_speed, path, lead_s, lead_v, cfg, speed_factor=1.0, front_offset=4.05,
                           times=geo.TIMES, lat_acc_max=None, stop_s=None):
    n = len(times)
    s = np.zeros(n)
    v = np.zeros(n)
    v[0] = max(v0_speed, 0.0)
    ab2 = 2.0 * np.sqrt(cfg.accel * cfg.decel)
    v_env = ref_speed_envelope(path, speed_factor, lat_acc_max)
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
        ref_idm_advance(cfg, s, v, k, a, None if gap is None else (gap, vl), ab2, dt)
    return s, v


# -- random inputs ---------------------------------------------------------------------------------------------------
def random_path(rng, n=None) -> Path:
    n = n or int(rng.integers(2, 260))
    ds = rng.choice([1.0, 0.999, 1.0001, 0.5, 2.0]) + rng.normal(0, 0.01, n - 1)
    ds[rng.random(n - 1) < 0.02] = 0.0  # repeated samples
    s = np.concatenate([[0.0], np.cumsum(np.maximum(ds, 0.0))])
    lim = np.repeat(rng.choice([5.0, 8.33, 13.4, 15.0, 22.2], 4), int(np.ceil(n / 4)))[:n]
    lim[rng.random(n) < 0.01] = 0.0
    k = rng.normal(0, 0.02, n) * (rng.random(n) < 0.5)
    k[rng.random(n) < 0.05] = 0.3
    xy = np.stack([s, np.zeros(n)], -1)
    return Path(s, xy, np.zeros(n), lim, k)


def random_leaders(rng, path, k):
    m = int(rng.integers(0, 6))
    ls = np.full((m, k), np.inf)
    lv = np.zeros((m, k))
    for i in range(m):
        on = rng.random(k) < rng.choice([0.2, 0.8, 1.0])
        start = rng.uniform(-2, path.s[-1])
        ls[i, on] = (start + rng.uniform(0, 12) * np.arange(k) * 0.2)[on]
        lv[i] = rng.uniform(0, 12, k) * rng.choice([0.0, 1.0])
    if m >= 2 and rng.random() < 0.5:  # exact ties between leaders (the first one wins in argmin)
        ls[1] = ls[0]
        lv[1] = lv[0] + 1.0
    if m and rng.random() < 0.2:
        ls[0, rng.integers(0, k)] = np.nan
        ls[-1, rng.integers(0, k)] = -np.inf
    if m and rng.random() < 0.3:  # a leader exactly at the -3 m boundary of the first step
        ls[0, 0] = 4.05 - 3.0
    return ls, lv


def test_interp1_matches_numpy():
    rng = np.random.default_rng(1)
    for trial in range(400):
        n = int(rng.integers(1, 40))
        xp = np.sort(rng.choice([rng.uniform(-5, 50, n), np.round(rng.uniform(-5, 50, n))], ))
        if trial % 3 == 0 and n > 2:
            xp[1] = xp[0]  # duplicates
        fp = rng.normal(0, 10, n)
        if trial % 7 == 0:
            fp[rng.integers(0, n)] = np.inf
        xs = np.concatenate([rng.uniform(xp[0] - 5, xp[-1] + 5, 30), xp, [xp[0], xp[-1], np.nextafter(xp[-1], np.inf),
                             np.nextafter(xp[0], -np.inf), np.nan, np.inf, -np.inf, -0.0, 0.0]])
        xpl, fpl = xp.tolist(), fp.tolist()
        with np.errstate(all="ignore"):
            ref = [float(np.interp(x, xp, fp)) for x in xs]
        got = [geo.interp1(float(x), xpl, fpl) for x in xs]
        assert same(ref, got), trial


def test_clip_as_min_max():
    vals = [0.0, -0.0, 1.0, -1.0, 2.4, -6.0, 2.4000000000000004, -6.000000000000001, np.nan, np.inf, -np.inf, 1e-300]
    for a in vals + list(np.random.default_rng(2).normal(0, 5, 2000)):
        for lo, hi in [(-6.0, 2.4), (-0.0, 1.0), (0.0, 1.0), (-1.0, -0.0), (-1.0, 0.0), (1.0, 1.0)]:
            assert same(float(np.clip(np.float64(a), lo, hi)), float(min(max(float(a), lo), hi))), (a, lo, hi)


@pytest.mark.parametrize("decel", [1.5, 0.7])
def test_speed_envelope_matches_reference(decel):
    rng = np.random.default_rng(3)
    for trial in range(300):
        path = random_path(rng)
        f = float(rng.choice([0.2, 0.4, 0.6, 0.8, 0.98, 1.0, 0.1, 0.55, 0.0]))
        lat = rng.choice([None, 2.6])
        env = geo.speed_envelope(path, f, lat, decel)
        assert env.dtype == np.float64
        assert same(env, ref_speed_envelope(path, f, lat, decel)), trial
        assert same(geo._speed_envelope_list(path, f, lat, decel), env)  # the cached list
        assert same(geo._speed_envelope_list(path, f, lat, decel), env)  # read back from the cache


def test_speed_envelope_float32_path():
    path = random_path(np.random.default_rng(4), 50)
    path32 = Path(path.s.astype(np.float32), path.xy, path.heading, path.speed_limit.astype(np.float32),
                  path.curvature.astype(np.float32))
    env = geo.speed_envelope(path32, 0.8, None)
    ref = ref_speed_envelope(path32, 0.8, None)
    assert env.dtype == ref.dtype and env.tobytes() == ref.tobytes()


@pytest.mark.parametrize("grid", ["TIMES2", "TIMES"])
def test_idm_rollout_arrays_matches_reference(grid):
    from asscg.adapters.nuplan_like.planners.expert import TIMES2

    times = TIMES2 if grid == "TIMES2" else geo.TIMES
    rng = np.random.default_rng(5 if grid == "TIMES2" else 6)
    cfgs = [IDMConfig(accel=1.6, decel=2.6, jam_gap=3.0, time_gap=1.3), IDMConfig()]
    for trial in range(400):
        path = random_path(rng)
        lead_s, lead_v = random_leaders(rng, path, len(times))
        cfg = cfgs[trial % 2]
        kw = dict(speed_factor=float(rng.choice([0.1, 0.2, 0.55, 0.6, 0.98, 1.0])),
                  front_offset=float(rng.choice([4.05, 4.0495])), times=times,
                  lat_acc_max=rng.choice([None, 2.6]),
                  stop_s=None if rng.random() < 0.5 else float(rng.uniform(-5, 120)))
        v0 = float(rng.choice([0.0, rng.uniform(0, 25), 30.0, -0.5]))
        s_ref, v_ref = ref_idm_rollout_arrays(v0, path, lead_s, lead_v, cfg, **kw)
        s, v = geo.idm_rollout_arrays(v0, path, lead_s, lead_v, cfg, **kw)
        assert same(s, s_ref) and same(v, v_ref), trial


def test_rollout_on_route_paths_of_a_scene():
    """Real route paths and occupancies of one scene (the expert's inputs), every speed factor."""
    from asscg.adapters.nuplan_like.planners.expert import LAT_ACC, SPEED_FACTORS, TIMES2, ExpertPlanner
    from asscg.adapters.nuplan_like.world.observation import build_privileged
    from asscg.adapters.nuplan_like.world.scenarios import generate
    from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld

    world = NuplanLikeWorld(generate("near_multiple_vehicles", 3), "near_multiple_vehicles/3", warmup_frames=2)
    priv = build_privileged(world)
    ex = ExpertPlanner()
    obs = priv.observation
    fxy, fh, sp = ex._forecast(priv)
    front = obs.ego.rear_axle_to_center + 0.5 * obs.ego.length
    n_leaders = 0
    for off in (0.0, 0.8, -0.8, 3.5):
        path = geo.route_path(obs, off)
        plain, antic, _ = ex._occupancy(path, obs.ego, obs.agents, fxy, fh, sp)
        for lead_s, lead_v in (plain, antic):
            n_leaders += int(np.isfinite(lead_s).any(axis=1).sum())
            for f in SPEED_FACTORS:
                for v0 in (obs.ego.speed, 0.0, 12.0):
                    args = (v0, path, lead_s, lead_v, ex.config)
                    kw = dict(speed_factor=f, front_offset=front, lat_acc_max=LAT_ACC, stop_s=None, times=TIMES2)
                    s_ref, v_ref = ref_idm_rollout_arrays(*args, **kw)
                    s, v = geo.idm_rollout_arrays(*args, **kw)
                    assert same(s, s_ref) and same(v, v_ref)
    assert n_leaders > 0


def test_path_caches_follow_reassigned_arrays():
    rng = np.random.default_rng(7)
    path = random_path(rng, 80)
    e1 = geo.speed_envelope(path, 0.8, 2.6)
    assert same(geo._speed_envelope_list(path, 0.8, 2.6), e1)
    path.speed_limit = path.speed_limit * 0.5
    assert same(geo._speed_envelope_list(path, 0.8, 2.6), ref_speed_envelope(path, 0.8, 2.6))
    path.speed_limit[10:20] = 3.0  # in place
    assert same(geo._speed_envelope_list(path, 0.8, 2.6), ref_speed_envelope(path, 0.8, 2.6))
    path.s = path.s * 2.0
    assert path.s_list() == path.s.tolist()
    path.s[5:] += 1.0
    assert path.s_list() == path.s.tolist()
    assert same(geo._speed_envelope_list(path, 0.8, 2.6), ref_speed_envelope(path, 0.8, 2.6))
    assert math.isfinite(sum(geo._speed_envelope_list(path, 0.8, 2.6)))


def test_leader_cache_follows_changed_values():
    from asscg.adapters.nuplan_like.planners.expert import TIMES2

    rng = np.random.default_rng(15)
    path = random_path(rng, 150)
    lead_s = np.full((2, len(TIMES2)), np.inf)
    lead_s[0] = 30.0 + np.arange(len(TIMES2)) * 0.5
    lead_v = np.full((2, len(TIMES2)), 2.5)
    cfg = IDMConfig()
    for _ in range(3):
        kw = dict(times=TIMES2, lat_acc_max=2.6)
        assert all(same(a, b) for a, b in zip(geo.idm_rollout_arrays(10.0, path, lead_s, lead_v, cfg, **kw),
                                              ref_idm_rollout_arrays(10.0, path, lead_s, lead_v, cfg, **kw)))
        lead_s[0] -= 12.0  # the same arrays, changed in place
        lead_s[1, 5:] = 8.0


# -- the expert's proposal score ---------------------------------------------------------------------------------
def ref_oriented_boxes_overlap(center_a, heading_a, length_a, width_a, center_b, heading_b, length_b, width_b):
    d = np.asarray(center_b, float) - np.asarray(center_a, float)
    dx, dy = d[..., 0], d[..., 1]
    ca, sa, cb, sb = np.cos(heading_a), np.sin(heading_a), np.cos(heading_b), np.sin(heading_b)
    la, wa = np.asarray(length_a, float) / 2, np.asarray(width_a, float) / 2
    lb, wb = np.asarray(length_b, float) / 2, np.asarray(width_b, float) / 2
    cos_ab = np.abs(ca * cb + sa * sb)
    sin_ab = np.abs(ca * sb - sa * cb)
    apart = np.abs(dx * ca + dy * sa) > la + lb * cos_ab + wb * sin_ab
    apart |= np.abs(-dx * sa + dy * ca) > wa + lb * sin_ab + wb * cos_ab
    apart |= np.abs(dx * cb + dy * sb) > lb + la * cos_ab + wa * sin_ab
    apart |= np.abs(-dx * sb + dy * cb) > wb + la * sin_ab + wa * cos_ab
    return ~apart


def ref_score(ego, path, s, v, ag, fxy, fheading, speed, lane_pts, lane_hw, progress_ref):
    from asscg.adapters.nuplan_like.planners.expert import DT2, K_SCORE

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
            over = ref_oriented_boxes_overlap(ctr[None], h[None], ego.length, ego.width, ax, ah, al[:, None],
                                              aw[:, None])
            if over.any():
                mi, ki = np.nonzero(over)
                for m_, k_ in zip(mi, ki):
                    rel = ax[m_, k_] - rear[k_]
                    ang = abs((np.arctan2(rel[1], rel[0]) - h[k_] + np.pi) % (2 * np.pi) - np.pi)
                    if v[k_] <= 0.05 or ang > np.radians(150):
                        continue
                    coll = 0.0
                    break
            if coll > 0:
                vel = np.stack([np.cos(ah), np.sin(ah)], -1) * asp[:, None, None]
                for tau in (0.3, 0.6, 0.9):
                    ks = np.arange(0, k)
                    ec = ctr[ks] + (v[ks] * tau)[:, None] * d[ks]
                    ac = ax[:, ks] + vel[:, ks] * tau
                    ov = ref_oriented_boxes_overlap(ec[None], h[ks][None], ego.length, ego.width, ac, ah[:, ks],
                                                    al[:, None], aw[:, None])
                    rel = ax[:, ks] - rear[ks][None]
                    ang = np.abs((np.arctan2(rel[..., 1], rel[..., 0]) - h[ks][None] + np.pi) % (2 * np.pi) - np.pi)
                    moving = (v[ks] > 0.05)[None]
                    if np.any(ov & (ang < np.radians(100)) & moving):
                        ttc = 0.0
                        break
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
    acc = np.diff(v[:k]) / DT2
    lat = v[:k] ** 2 * np.abs(np.interp(s[:k], path.s, path.curvature))
    comf = 1.0 if (acc.min(initial=0) > -4.0 and acc.max(initial=0) < 2.4 and lat.max() < 4.5) else 0.0
    lim = np.interp(s[:k], path.s, path.speed_limit)
    over = np.maximum(v[:k] - lim, 0.0).sum() * DT2
    slc = max(0.0, 1.0 - over / (2.23 * 4.0))
    prog = float(s[k - 1])
    return coll * dac, ttc, slc, comf, prog


def ref_window_min(ls, w):
    m, k = ls.shape
    out = np.full_like(ls, np.inf)
    for j in range(k):
        out[:, j] = ls[:, j:j + w + 1].min(axis=1)
    return out


def test_speed_envelope_braking_chains():
    """Caps that drop ahead (curves, a zero limit, repeated samples): long braking chains and their ends."""
    rng = np.random.default_rng(8)
    for trial in range(300):
        n = int(rng.integers(2, 300))
        s = np.concatenate([[0.0], np.cumsum(rng.choice([1.0, 0.0, 0.3, 1.7], n - 1, p=[0.85, 0.03, 0.06, 0.06]))])
        lim = np.full(n, float(rng.choice([8.33, 13.4, 22.2])))
        for _ in range(int(rng.integers(0, 4))):
            a = int(rng.integers(0, n))
            lim[a:a + int(rng.integers(1, 40))] = float(rng.choice([0.0, 2.0, 5.0, 11.0, 30.0]))
        k = np.zeros(n)
        for _ in range(int(rng.integers(0, 3))):
            a = int(rng.integers(0, n))
            k[a:a + int(rng.integers(1, 30))] = rng.uniform(0.01, 0.3)
        path = Path(s, np.stack([s, 0 * s], -1), 0 * s, lim, k)
        for f in (0.2, 0.98, 1.0):
            for lat in (None, 2.6):
                assert same(geo.speed_envelope(path, f, lat), ref_speed_envelope(path, f, lat)), trial


def test_speed_envelope_float32_arc_length():
    path = random_path(np.random.default_rng(9), 120)
    path32 = Path(path.s.astype(np.float32), path.xy, path.heading, path.speed_limit, path.curvature)
    env, ref = geo.speed_envelope(path32, 0.8, 2.6), ref_speed_envelope(path32, 0.8, 2.6)
    assert env.dtype == ref.dtype and env.tobytes() == ref.tobytes()


def ref_idm_rollout(v0_speed, path, leaders, cfg, speed_factor=1.0, front_offset=4.05, times=geo.TIMES,
                    cruise=None, lat_acc_max=None):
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
        ref_idm_advance(cfg, s, v, k, a, best, ab2, dt)
    return s, v


def test_idm_rollout_matches_reference():
    rng = np.random.default_rng(10)
    times = geo.TIMES
    for trial in range(200):
        path = random_path(rng)
        lead_s, lead_v = random_leaders(rng, path, len(times))
        leaders = [(ls, lv) for ls, lv in zip(lead_s, lead_v)]
        if rng.random() < 0.3:
            leaders.append((np.full(len(times), float(rng.uniform(0, 60))), np.zeros(len(times))))  # a stop line
        kw = dict(speed_factor=float(rng.choice([1.0, 0.8])), front_offset=float(rng.choice([4.05, 4.0495])),
                  cruise=rng.choice([None, 5.0, 11.1, 30.0]), lat_acc_max=rng.choice([None, None, 2.6]))
        cfg = IDMConfig() if trial % 2 else IDMConfig(accel=1.6, decel=2.6, jam_gap=3.0, time_gap=1.3)
        v0 = float(rng.choice([0.0, rng.uniform(0, 25), -1.0]))
        s_ref, v_ref = ref_idm_rollout(v0, path, leaders, cfg, **kw)
        s, v = geo.idm_rollout(v0, path, leaders, cfg, **kw)
        assert same(s, s_ref) and same(v, v_ref), trial


def test_window_min_matches_reference():
    from asscg.adapters.nuplan_like.planners.expert import _window_min

    rng = np.random.default_rng(11)
    for trial in range(300):
        m, k = int(rng.integers(1, 6)), int(rng.integers(1, 45))
        ls = np.where(rng.random((m, k)) < 0.5, np.inf, rng.uniform(-5, 80, (m, k)))
        if trial % 5 == 0:
            ls[rng.random((m, k)) < 0.1] = np.nan
        if trial % 7 == 0:
            ls[0, rng.integers(0, k)] = rng.choice([0.0, -0.0])
        if trial % 3 == 0:
            ls[:, rng.integers(0, k):] = ls[:, :1]  # repeated values
        w = int(rng.choice([1, 3, 12, 50]))
        assert same(_window_min(ls, w), ref_window_min(ls, w)), trial


def ref_project(xy_path, s_path, point):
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


def test_project_many_matches_project():
    from asscg.adapters.nuplan_like.world.observation import project, project_many

    rng = np.random.default_rng(12)
    for trial in range(200):
        n = int(rng.integers(2, 80))
        xy = np.cumsum(rng.normal(0, 1, (n, 2)) + [1.0, 0.0], axis=0) + rng.uniform(-500, 500, 2)
        if trial % 4 == 0 and n > 3:
            xy[2] = xy[1]  # a zero-length segment
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        pts = np.concatenate([xy[rng.integers(0, n, 5)], xy[rng.integers(0, n, 5)] + rng.normal(0, 3, (5, 2)),
                              rng.uniform(xy.min(0) - 20, xy.max(0) + 20, (10, 2))])
        s_m, lat_m, i_m = project_many(xy, s, pts)
        for p, a, b, c in zip(pts, s_m, lat_m, i_m):
            ref = ref_project(xy, s, p)
            assert same(ref[:2], [a, b]) and ref[2] == c and project(xy, s, p) == ref, trial


def _captured_scores(scenes, frames):
    """The expert's _score arguments (one tuple per proposal) over some frames of real scenes."""
    from asscg.adapters.nuplan_like.planners.expert import ExpertPlanner
    from asscg.adapters.nuplan_like.world.observation import build_privileged
    from asscg.adapters.nuplan_like.world.scenarios import generate
    from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld

    out = []
    planner = ExpertPlanner()
    orig = planner._score_many

    def capture(ego, proposals, ag, fxy, fh, sp, lane_pts, lane_hw):
        out.extend((ego, path, s, v, ag, fxy, fh, sp, lane_pts, lane_hw, None) for path, s, v in proposals)
        return orig(ego, proposals, ag, fxy, fh, sp, lane_pts, lane_hw)

    planner._score_many = capture
    for stype, seed in scenes:
        world = NuplanLikeWorld(generate(stype, seed), f"{stype}/{seed}", warmup_frames=5)
        planner.reset(None)
        for _ in range(frames):
            world.step(planner.plan(build_privileged(world)))
    return out


def _crash_into(args, rng):
    """A variant of a _score call with one near agent's forecast moved onto the proposal's boxes (collisions,
    TTC hits from every side, at random steps and headings)."""
    from asscg.adapters.nuplan_like.planners.expert import K_SCORE

    ego, path, s, v, ag, fxy, fh, speed, lane_pts, lane_hw, ref = args
    if not ag.n:
        return None
    fxy, fh = fxy.copy(), fh.copy()
    m = int(rng.integers(0, ag.n))
    rear, h = path.at(s[:K_SCORE])
    k0 = int(rng.integers(0, K_SCORE))
    off = rng.normal(0, 2.5, 2) + rng.choice([0.0, 6.0, -6.0]) * np.array([np.cos(h[k0]), np.sin(h[k0])])
    fxy[m, :K_SCORE] = rear[k0] + off + (np.arange(K_SCORE) - k0)[:, None] * rng.normal(0, 0.5, 2)
    fh[m, :K_SCORE] = rng.uniform(-np.pi, np.pi)
    if rng.random() < 0.1:
        fh[m, 3] = np.nan
    v = v.copy()
    if rng.random() < 0.3:
        v[: int(rng.integers(0, K_SCORE))] = 0.0
    return (ego, path, s, v, ag, fxy, fh, speed, lane_pts, lane_hw, ref)


def test_score_matches_reference():
    from asscg.adapters.nuplan_like.planners.expert import ExpertPlanner

    calls = _captured_scores([("near_multiple_vehicles", 3), ("starting_left_turn", 1)], 6)
    rng = np.random.default_rng(13)
    variants = [c for c in (_crash_into(a, rng) for a in calls for _ in range(3)) if c is not None]
    outcomes = set()
    ex = ExpertPlanner()
    for a in calls + variants:
        ref = ref_score(*a)
        assert same(ex._score(*a), ref)
        outcomes.add(ref[:2])
    assert {(0.0, 1.0), (1.0, 0.0), (1.0, 1.0)} <= outcomes  # at-fault collisions and TTC hits were exercised


def ref_long_collision(ego, path, s, per, fxy, fh):
    if per.n == 0:
        return False
    ks = np.arange(0, len(s), 2)
    rear, h = path.at(s[ks])
    ctr = rear + ego.rear_axle_to_center * np.stack([np.cos(h), np.sin(h)], -1)
    over = ref_oriented_boxes_overlap(ctr[None], h[None], ego.length, ego.width, fxy[:, ks], fh[:, ks],
                                      per.length[:, None], per.width[:, None])
    if not over.any():
        return False
    mi, ki = np.nonzero(over)
    for m_, k_ in zip(mi, ki):
        rel = fxy[m_, ks[k_]] - rear[k_]
        ang = abs((np.arctan2(rel[1], rel[0]) - h[k_] + np.pi) % (2 * np.pi) - np.pi)
        if ang < np.radians(120):
            return True
    return False


def test_long_collision_matches_reference():
    from types import SimpleNamespace

    from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner

    calls = _captured_scores([("near_multiple_vehicles", 3)], 4)
    rng = np.random.default_rng(14)
    slow = DeliberativePlanner(budget=0)
    hits = set()
    for a in calls + [c for c in (_crash_into(a, rng) for a in calls) if c is not None]:
        ego, path, s, v, ag, fxy, fh = a[:7]
        s = np.concatenate([s, s[-1] + np.cumsum(np.full(len(fxy[0]) - len(s), 0.5))]) if len(s) < fxy.shape[1] \
            else s
        per = SimpleNamespace(n=ag.n, length=ag.length, width=ag.width)
        ref = ref_long_collision(ego, path, s, per, fxy, fh)
        assert slow._long_collision(ego, path, s, per, fxy, fh) == ref
        hits.add(ref)
    assert hits == {True, False}


def ref_predict(obs, per):
    from asscg.adapters.nuplan_like.planners.expert import TIMES2

    k = len(TIMES2)
    if per.n == 0:
        return np.zeros((0, k, 2)), np.zeros((0, k)), np.zeros(0)
    speed = np.linalg.norm(per.velocity, axis=1)
    fxy = per.xy[:, None, :] + per.velocity[:, None, :] * TIMES2[None, :, None]
    fh = np.repeat(per.heading[:, None], k, 1)
    lanes = [(lane, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(lane.xy, axis=0), axis=1))]))
             for lane in obs.lanes if len(lane.xy) >= 2]
    succ = {lane.lane_id: (lane, s) for lane, s in lanes}
    for i in range(per.n):
        if per.kind[i] != "vehicle" or speed[i] < 0.3 or not lanes:
            continue
        best, best_cost = None, np.inf
        for lane, s_l in lanes:
            s_i, lat, seg = ref_project(lane.xy, s_l, per.xy[i])
            dh = abs((lane.heading[min(seg, len(lane.heading) - 1)] - per.heading[i] + np.pi) % (2 * np.pi) - np.pi)
            cost = abs(lat) + 4.0 * dh
            if cost < best_cost:
                best, best_cost = (lane, s_l, s_i, lat), cost
        if best is None or best_cost > 3.0:
            continue
        lane, s_l, s_i, lat = best
        xy_c, s_c = lane.xy, s_l
        if lane.successors and lane.successors[0] in succ:
            nxt, s_n = succ[lane.successors[0]]
            xy_c = np.concatenate([lane.xy, nxt.xy[1:]])
            s_c = np.concatenate([s_l, s_l[-1] + s_n[1:]])
        q = s_i + speed[i] * TIMES2
        x = np.interp(q, s_c, xy_c[:, 0])
        y = np.interp(q, s_c, xy_c[:, 1])
        over = q > s_c[-1]
        hh = np.unwrap(np.arctan2(np.gradient(xy_c[:, 1]), np.gradient(xy_c[:, 0])))
        h = np.interp(q, s_c, hh)
        if over.any():
            x[over] = xy_c[-1, 0] + np.cos(hh[-1]) * (q[over] - s_c[-1])
            y[over] = xy_c[-1, 1] + np.sin(hh[-1]) * (q[over] - s_c[-1])
        nx, ny = -np.sin(h), np.cos(h)
        fxy[i] = np.stack([x + lat * nx, y + lat * ny], -1)
        fh[i] = h
    return fxy, fh, speed


def test_slow_predict_matches_reference():
    from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner
    from asscg.adapters.nuplan_like.world.idm import IDMPlanner
    from asscg.adapters.nuplan_like.world.observation import build_observation
    from asscg.adapters.nuplan_like.world.scenarios import generate
    from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld

    slow = DeliberativePlanner(budget=0)
    n_pred = 0
    for stype, seed in [("near_multiple_vehicles", 3), ("starting_right_turn", 2)]:
        world = NuplanLikeWorld(generate(stype, seed), f"{stype}/{seed}", warmup_frames=5)
        idm = IDMPlanner()
        for f in range(12):
            obs = build_observation(world)
            if f % 4 == 0:
                per = slow.perceive(obs)
                ref = ref_predict(obs, per)
                got = slow.predict(obs, per)
                assert all(same(a, b) for a, b in zip(ref, got))
                n_pred += per.n
            world.step(idm.plan(obs))
    assert n_pred > 0


def test_neighbour_vehicles_match_highway_env():
    """FastRoad's cached lane searches find the same front / rear vehicles as highway-env's loop."""
    from highway_env.road.road import Road

    from asscg.adapters.nuplan_like.world.idm import IDMPlanner
    from asscg.adapters.nuplan_like.world.observation import build_observation
    from asscg.adapters.nuplan_like.world.scenarios import generate
    from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld

    n = 0
    for stype, seed in [("near_multiple_vehicles", 3), ("starting_left_turn", 1)]:
        world = NuplanLikeWorld(generate(stype, seed), f"{stype}/{seed}", warmup_frames=5)
        road, idm = world.road, IDMPlanner()
        for f in range(8):
            road._snapshot()  # as inside road.act()
            for veh in road.vehicles:
                lanes = {veh.lane_index, getattr(veh, "target_lane_index", None)} - {None}
                for li in lanes:
                    assert road.neighbour_vehicles(veh, li) == Road.neighbour_vehicles(road, veh, li)
                    n += 1
            road._snap = None
            world.step(idm.plan(build_observation(world)))
    assert n > 50


def test_observations_match_reference():
    """Lanes in range (all at once), cached stop points and history accelerations: the same observations."""
    from asscg.adapters.nuplan_like.world import observation as ob
    from asscg.adapters.nuplan_like.world.idm import IDMPlanner
    from asscg.adapters.nuplan_like.world.scenarios import generate
    from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld

    def ref_lanes(world, center, radius):
        return [g for g in world.lanes.values() if np.min(np.sum((g.xy - center[None]) ** 2, axis=1)) <= radius ** 2]

    for stype, seed in [("starting_straight_traffic_light_intersection_traversal", 1), ("changing_lane", 2)]:
        world = NuplanLikeWorld(generate(stype, seed), f"{stype}/{seed}", warmup_frames=3)
        idm = IDMPlanner()
        for _ in range(4):
            c = world.snapshots[-1].ego_center
            for r in (80.0, 30.0, np.inf):
                assert [g.lane_id for g in ob._lanes_within(world, c, r)] == [g.lane_id for g in ref_lanes(world, c, r)]
            far = c + 1e4
            assert ob._lanes_within(world, far, 80.0) == ref_lanes(world, far, 80.0) == []
            obs = ob.build_observation(world)
            for s, row in zip(world.snapshots[-len(obs.ego.history):], obs.ego.history[-len(world.snapshots):]):
                assert row[5] == float(np.dot(s.ego_acc, [np.cos(s.ego_heading), np.sin(s.ego_heading)]))
            for light, (idx, s_line, _) in zip(obs.lights, world.setup.stop_lines):
                assert same(light.stop_xy, world.road.network.get_lane(idx).position(s_line, 0.0))
            world.step(idm.plan(obs))


def _frames(calls):
    """Consecutive _score calls of one frame (same ego, agents, forecasts, lanes): [(context, proposals)]."""
    groups = []
    for a in calls:
        ctx = (a[0], a[4], a[5], a[6], a[7], a[8], a[9])
        if groups and all(x is y for x, y in zip(groups[-1][0], ctx)):
            groups[-1][1].append((a[1], a[2], a[3]))
        else:
            groups.append((ctx, [(a[1], a[2], a[3])]))
    return groups


def test_score_many_matches_reference():
    """All proposals of a frame scored together (as the planners do), also with an agent forced onto them."""
    from asscg.adapters.nuplan_like.planners.expert import ExpertPlanner

    calls = _captured_scores([("near_multiple_vehicles", 3), ("waiting_for_pedestrian_to_cross", 2)], 5)
    rng = np.random.default_rng(16)
    ex = ExpertPlanner()
    outcomes = set()
    for (ego, ag, fxy, fh, sp, lane_pts, lane_hw), props in _frames(calls):
        variants = [(fxy, fh)]
        for _ in range(3):  # one agent moved onto some proposal's boxes, for every proposal of the frame
            path, s, v = props[int(rng.integers(0, len(props)))]
            moved = _crash_into((ego, path, s, v, ag, fxy, fh, sp, lane_pts, lane_hw, None), rng)
            if moved is not None:
                variants.append((moved[5], moved[6]))
        for fx_, fh_ in variants:
            got = ex._score_many(ego, props, ag, fx_, fh_, sp, lane_pts, lane_hw)
            for (path, s, v), g in zip(props, got):
                ref = ref_score(ego, path, s, v, ag, fx_, fh_, sp, lane_pts, lane_hw, None)
                assert same(g, ref)
                outcomes.add(ref[:2])
    assert {(0.0, 1.0), (1.0, 1.0)} <= outcomes


def test_row_sums_are_the_sums_of_the_rows():
    rng = np.random.default_rng(17)
    for n in (1, 2, 5, 21, 40):
        for k in (5, 8, 16, 21, 41, 130):
            a = np.maximum(rng.normal(0, 1, (n, k)) * 10 ** rng.uniform(-3, 3, (n, 1)), 0.0)
            assert same(a.sum(axis=1), [row.sum() for row in a])


def test_long_collisions_of_many_plans_match_reference():
    from types import SimpleNamespace

    from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner

    calls = _captured_scores([("near_multiple_vehicles", 3), ("stopping_with_lead", 1)], 4)
    rng = np.random.default_rng(18)
    slow = DeliberativePlanner(budget=0)
    hits = set()
    for (ego, ag, fxy, fh, sp, _, _), props in _frames(calls):
        variants = [(fxy, fh)]
        for _ in range(2):
            path, s, v = props[int(rng.integers(0, len(props)))]
            moved = _crash_into((ego, path, s, v, ag, fxy, fh, sp, None, None, None), rng)
            if moved is not None:
                variants.append((moved[5], moved[6]))
        per = SimpleNamespace(n=ag.n, length=ag.length, width=ag.width)
        for fx_, fh_ in variants:
            for path in {id(p): p for p, _, _ in props}.values():
                plans = [s for p, s, _ in props if p is path]
                got = slow._long_collisions(ego, path, plans, per, fx_, fh_)
                ref = [ref_long_collision(ego, path, s, per, fx_, fh_) for s in plans]
                assert got.tolist() == ref
                hits.update(ref)
    assert hits == {True, False}
