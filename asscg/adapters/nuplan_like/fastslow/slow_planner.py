"""The deliberative slow planner (the LLM analogue of AsyncDriver): perceive far, predict, search, explain.

Per query it

1. **perceives** the whole observation (agents within 80 m, the route 300 m ahead, all light states), wider than
   the fast planner's 40 m / 60 m, but imperfectly: agent positions and velocities get noise whose standard
   deviation grows with range (``noise_per_m`` x distance; drawn from a generator seeded by the scene id and
   the frame, i.e. sensor noise, not keyed to scenario types or gate decisions), and agents in the angular
   shadow of a closer long vehicle (> ``long_vehicle_m``) are not seen at all;
2. **predicts** the other agents with its own model: vehicles follow their nearest lane centreline at their
   current speed, pedestrians walk straight. The model never reacts to the ego: it is exactly where it departs
   from the simulator's reactive IDM/MOBIL traffic (a gap that opens because a car yields, a leader that
   brakes for a light it cannot see, ...);
3. **searches** manoeuvres: target lane (route lane, hold the current lane, neighbour lanes) x speed profile
   (``3 + 2 * budget`` IDM speed factors) x yield/go to crossing traffic, each rolled out for 8 s with an IDM
   ego against its predictions, then scored with the PDM-style score of the expert (at-fault collision, TTC,
   drivable area, speed limit, comfort over 4 s; progress and collisions over the full 8 s); ``budget`` also
   sets how many refinement rounds re-search speed factors around the best manoeuvre. Compute grows with the
   budget (``bench/nuplan_planner_latency.py`` measures it);
4. **answers** with a fixed-size latent (:data:`GUIDANCE_DIM`: manoeuvre one-hot, speed factor, yield flag,
   value, stop distance, the planned speed profile at 0.5 s steps and the planned lateral offset from the route
   at 1 s steps) and a readable intent.

Its advice goes stale by construction of the latent: the speed profile is "from the query time", so a cached
latent replayed later describes a scene that has moved on.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..metrics.geometry import overlap_from_parts
from ..planners.expert import LAT_ACC, TIMES2, ExpertPlanner, _may_touch
from ..world.geometry import IDMConfig, Path, idm_rollout_arrays, route_offset, route_path, stop_line_obstacles
from ..world.observation import Observation, project_many

GUIDANCE_DIM = 32
LANES = ("route", "hold", "left", "right")
STOP_DECEL = 2.0
"""Deceleration [m/s^2] that places the stop point of a ``rollout(..., stop=True)`` that would not stop by itself."""
STOP_MIN_M = 5.0
"""Nearest such stop point [m ahead of the ego's front]."""


@dataclass
class SlowDecision:
    """The chosen manoeuvre: its key, path, planned (s, v) on the 0.2 s grid, value and readable intent."""

    lane: str
    offset: float
    speed_factor: float
    yields: bool
    path: Path
    s: np.ndarray
    v: np.ndarray
    value: float
    stop_s: float | None
    n_evaluated: int
    intent: str = ""


@dataclass(frozen=True)
class LaneSummary:
    """One lane target as this planner's own perception and prediction see it: its full-speed plan (speed
    factor 1, rolled out and scored exactly like a search candidate). What a scene describer of the slow stack's
    view can say about a lane, without deciding anything (the language planner's prompt carries it).

    Attributes:
        offset_m: the target's lateral offset from the route centreline [m] (left +).
        reach_m: arc length the plan covers in the 8 s horizon [m].
        end_speed: its speed at 8 s [m/s].
        risk: "unsafe" (it collides with a predicted agent or leaves the drivable area), "close" (time to
            collision under the PDM threshold), else "none".
        yield_reach_m / yield_end_speed / yield_risk: the same plan yielding to crossing agents (their
            anticipating occupancy); None where no crossing agent occupies the target's corridor.
    """

    offset_m: float
    reach_m: float
    end_speed: float
    risk: str
    yield_reach_m: float | None = None
    yield_end_speed: float | None = None
    yield_risk: str | None = None


RISKS = ("none", "close", "unsafe")


def _risk(row) -> str:
    mult, ttc = row[8], row[9]
    return "unsafe" if mult <= 0 else ("close" if ttc <= 0 else "none")


class DeliberativePlanner:
    """The slow planner (see the module docstring).

    Args:
        budget: search budget (>= 0): speed factors per lane = 3 + 2 * budget, refinement rounds = budget.
        noise_per_m: position noise std per metre of range [m/m]; velocity noise is half of it [(m/s)/m].
        long_vehicle_m: vehicles longer than this [m] occlude what is behind them.
        range_m: perception range [m] (the observation itself stops at 80 m).
        noise_seed: which sensor-noise draw (0: the one every label and checkpoint was made with; another value
            gives an independent draw of the same distribution, e.g. to measure how much the noise decides).
    """

    name = "deliberative"

    def __init__(self, budget: int = 3, noise_per_m: float = 0.02, long_vehicle_m: float = 7.5,
                 range_m: float = 80.0, config: IDMConfig | None = None, noise_seed: int = 0):
        if budget < 0:
            raise ValueError(f"slow planner budget must be >= 0, got {budget}")
        self.budget = int(budget)
        self.noise_per_m = float(noise_per_m)
        self.long_vehicle_m = float(long_vehicle_m)
        self.range_m = float(range_m)
        self.noise_seed = int(noise_seed)
        self._pdm = ExpertPlanner(config)  # its corridor occupancy and PDM-style scoring, reused as is

    # -- perception --------------------------------------------------------------------------------------------
    def perceive(self, obs: Observation) -> SimpleNamespace:
        """What the slow planner believes is around: noisy at range, blind behind long vehicles."""
        ag = obs.agents
        ego_c = np.asarray(obs.ego.center_xy, np.float64)
        if ag.n == 0:
            z = np.zeros
            return SimpleNamespace(n=0, ids=(), kind=(), xy=z((0, 2)), heading=z(0), velocity=z((0, 2)),
                                   length=z(0), width=z(0), occluded=0)
        xy = np.array(ag.xy, np.float64)
        rel = xy - ego_c
        dist = np.linalg.norm(rel, axis=1)
        keep = dist < self.range_m
        # occlusion: the angular shadow of each closer long vehicle
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        long_idx = [i for i in range(ag.n) if ag.kind[i] == "vehicle" and ag.length[i] > self.long_vehicle_m]
        occluded = np.zeros(ag.n, bool)
        for i in long_idx:
            c, s = np.cos(ag.heading[i]), np.sin(ag.heading[i])
            hl, hw = 0.5 * ag.length[i], 0.5 * ag.width[i]
            corners = xy[i] + np.array([[hl, hw], [hl, -hw], [-hl, hw], [-hl, -hw]]) @ np.array([[c, s], [-s, c]])
            ang = np.arctan2(corners[:, 1] - ego_c[1], corners[:, 0] - ego_c[0])
            d_ang = (ang - bearing[i] + np.pi) % (2 * np.pi) - np.pi
            lo, hi = d_ang.min(), d_ang.max()
            rel_b = (bearing - bearing[i] + np.pi) % (2 * np.pi) - np.pi
            near_corner = np.min(np.linalg.norm(corners - ego_c, axis=1))
            occluded |= (rel_b > lo) & (rel_b < hi) & (dist > near_corner + 0.5 * ag.length[i])
        occluded[long_idx] = False
        keep &= ~occluded
        salt = f":{self.noise_seed}" if self.noise_seed else ""  # seed 0 keeps the original draws
        rng = np.random.default_rng(zlib.crc32(f"{obs.scene_id}:{obs.frame}{salt}".encode()))
        noise_xy = rng.standard_normal((ag.n, 2)) * (self.noise_per_m * dist)[:, None]
        noise_v = rng.standard_normal((ag.n, 2)) * (0.5 * self.noise_per_m * dist)[:, None]
        idx = np.flatnonzero(keep)
        return SimpleNamespace(n=len(idx), ids=tuple(ag.ids[i] for i in idx), kind=tuple(ag.kind[i] for i in idx),
                               xy=(xy + noise_xy)[idx], heading=np.asarray(ag.heading, np.float64)[idx],
                               velocity=(np.asarray(ag.velocity, np.float64) + noise_v)[idx],
                               length=np.asarray(ag.length, np.float64)[idx],
                               width=np.asarray(ag.width, np.float64)[idx], occluded=int(occluded.sum()))

    # -- prediction ---------------------------------------------------------------------------------------------
    def predict(self, obs: Observation, per: SimpleNamespace):
        """Lane-following constant-speed forecasts on the 0.2 s grid: ([M, K, 2], [M, K], [M] speeds)."""
        k = len(TIMES2)
        if per.n == 0:
            return np.zeros((0, k, 2)), np.zeros((0, k)), np.zeros(0)
        speed = np.linalg.norm(per.velocity, axis=1)
        fxy = per.xy[:, None, :] + per.velocity[:, None, :] * TIMES2[None, :, None]
        fh = np.repeat(per.heading[:, None], k, 1)
        lanes = [(lane, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(lane.xy, axis=0), axis=1))]))
                 for lane in obs.lanes if len(lane.xy) >= 2]
        succ = {lane.lane_id: (lane, s) for lane, s in lanes}
        # the moving vehicles, each matched to the lane of least cost (all of them projected onto a lane at once)
        movers = [i for i in range(per.n) if per.kind[i] == "vehicle" and not speed[i] < 0.3] if lanes else []
        if movers:
            pts, head = per.xy[movers], per.heading[movers]
            match = []  # per lane: (s, lat, cost) of every mover
            for lane, s_l in lanes:
                s_i, lat, seg = project_many(lane.xy, s_l, pts)
                h_lane = lane.heading[np.minimum(seg, len(lane.heading) - 1)]
                dh = np.abs((h_lane - head + np.pi) % (2 * np.pi) - np.pi)
                match.append((s_i, lat, np.abs(lat) + 4.0 * dh))
            costs = np.stack([m[2] for m in match], 1)  # [A, L]
        chains: dict = {}
        for a, i in enumerate(movers):
            valid = costs[a] < np.inf  # the first strictly smallest cost wins; NaN never does
            if not valid.any():
                continue
            j = int(np.argmin(np.where(valid, costs[a], np.inf)))
            if costs[a, j] > 3.0:
                continue
            (lane, s_l), (s_all, lat_all, _) = lanes[j], match[j]
            best = (lane, s_l, float(s_all[a]), float(lat_all[a]))
            lane, s_l, s_i, lat = best
            chain = chains.get(j)
            if chain is None:  # the lane extended through its first successor, with headings (per lane, once)
                xy_c, s_c = lane.xy, s_l
                if lane.successors and lane.successors[0] in succ:
                    nxt, s_n = succ[lane.successors[0]]
                    xy_c = np.concatenate([lane.xy, nxt.xy[1:]])
                    s_c = np.concatenate([s_l, s_l[-1] + s_n[1:]])
                hh = np.unwrap(np.arctan2(np.gradient(xy_c[:, 1]), np.gradient(xy_c[:, 0])))
                chain = chains[j] = (xy_c, s_c, hh)
            xy_c, s_c, hh = chain
            q = s_i + speed[i] * TIMES2
            x = np.interp(q, s_c, xy_c[:, 0])
            y = np.interp(q, s_c, xy_c[:, 1])
            over = q > s_c[-1]
            h = np.interp(q, s_c, hh)
            if over.any():  # past the known lane: straight on
                x[over] = xy_c[-1, 0] + np.cos(hh[-1]) * (q[over] - s_c[-1])
                y[over] = xy_c[-1, 1] + np.sin(hh[-1]) * (q[over] - s_c[-1])
            nx, ny = -np.sin(h), np.cos(h)
            fxy[i] = np.stack([x + lat * nx, y + lat * ny], -1)
            fh[i] = h
        return fxy, fh, speed

    # -- search ------------------------------------------------------------------------------------------------------
    def _lane_targets(self, obs: Observation) -> list[tuple[str, float]]:
        e0 = route_offset(obs)
        out = [("route", 0.0)]
        if abs(e0) > 1.0:
            out.append(("hold", float(e0)))
        # neighbour lanes of the route lane, 30 m ahead, if a lane centre lies there
        s_q = min(30.0, float(obs.route_s[-1]))
        p = np.array([np.interp(s_q, obs.route_s, obs.route_xy[:, 0]), np.interp(s_q, obs.route_s, obs.route_xy[:, 1])])
        h = float(np.interp(s_q, obs.route_s, obs.route_heading))
        n = np.array([-np.sin(h), np.cos(h)])
        for name, sign in (("left", 1.0), ("right", -1.0)):
            for lane in obs.lanes:
                off = sign * lane.width
                if abs(off - e0) < 1.0 and abs(e0) > 1.0:
                    continue  # that is the "hold" target
                if np.min(np.linalg.norm(lane.xy - (p + off * n)[None], axis=1)) < 0.8:
                    out.append((name, off))
                    break
        return out

    def _long_collision(self, ego, path: Path, s: np.ndarray, per, fxy, fh) -> bool:
        """At-fault-ish collision with the predicted agents over the whole 8 s (every 0.4 s)."""
        return bool(self._long_collisions(ego, path, [s], per, fxy, fh)[0])

    def _long_collisions(self, ego, path: Path, plans: list, per, fxy, fh) -> np.ndarray:
        """:meth:`_long_collision` of each planned ``s`` (arrays of one length) on ``path``, computed together.

        Agents that cannot touch the ego box of any plan at any of the steps are left out of the overlap test
        (the expert's :func:`~asscg.adapters.nuplan_like.planners.expert._may_touch`; the agents' box parts are
        prepared once per frame), and the plans share one separating-axis test: the decisions of testing every
        agent for each plan alone."""
        n = len(plans)
        out = np.zeros(n, bool)
        if per.n == 0 or n == 0:
            return out
        ks = np.arange(0, len(plans[0]), 2)
        rear, h = path.at(np.stack([s[ks] for s in plans]))  # [P, K', 2], [P, K']
        ca, sa = np.cos(h), np.sin(h)
        ctr = rear + ego.rear_axle_to_center * np.stack([ca, sa], -1)
        agents = self._long_agents(per, fxy, fh, ks)
        la, wa = np.asarray(ego.length, float) / 2, np.asarray(ego.width, float) / 2
        dxy = agents.ax[None] - ctr[:, None]  # [P, M, K', 2]
        rows = slice(None)
        if np.isfinite(ca).all() and np.isfinite(sa).all() and np.isfinite(la) and np.isfinite(wa):
            rows = _may_touch(dxy, agents, max(float(la), float(wa)))
            if rows.size == 0:
                return out
            dxy = dxy[:, rows]
        over = overlap_from_parts(dxy[..., 0], dxy[..., 1], ca[:, None], sa[:, None], la, wa, agents.cb[rows],
                                  agents.sb[rows], agents.lb[rows], agents.wb[rows])  # [P, M', K']
        ax = agents.ax[rows]
        for p in np.flatnonzero(over.any(axis=(1, 2))).tolist():
            mi, ki = np.nonzero(over[p])
            for m_, k_ in zip(mi, ki):
                rel = ax[m_, k_] - rear[p, k_]
                ang = abs((np.arctan2(rel[1], rel[0]) - h[p, k_] + np.pi) % (2 * np.pi) - np.pi)
                if ang < np.radians(120):
                    out[p] = True
                    break
        return out

    def _long_agents(self, per, fxy, fh, ks: np.ndarray) -> "_LongAgents":
        key = (per, fxy, fh)
        cached = self.__dict__.get("_long_cache")
        if cached is not None and all(a is b for a, b in zip(cached[0], key)) and np.array_equal(cached[1], ks):
            return cached[2]
        out = _LongAgents(fxy[:, ks], fh[:, ks], per.length, per.width)
        self._long_cache = (key, ks, out)
        return out

    def _evaluate(self, obs, per, fxy, fh, speed, lane_pts, lane_hw, lane: str, off: float, factors, modes_cache,
                  stop_at: float | None = None):
        ego = obs.ego
        front = ego.rear_axle_to_center + 0.5 * ego.length
        key = (lane, round(off, 3))
        if key not in modes_cache:
            path = route_path(obs, off, blend_m=1.0 if lane == "hold" else None)
            stops = stop_line_obstacles(obs, path, TIMES2, ego.speed)
            stop_s = min((float(st[0][0]) for st in stops), default=None)
            plain, antic, any_cross = self._pdm._occupancy(path, ego, per, fxy, fh, speed)
            modes = [(False, plain)] + ([(True, antic)] if any_cross else [])
            modes_cache[key] = (path, stop_s, modes)
        path, stop_s, modes = modes_cache[key]
        if stop_at is not None:  # an extra stop point (``rollout(..., stop=True)``)
            stop_s = float(stop_at) if stop_s is None else min(stop_s, float(stop_at))
        rolled = []
        for yields, (lead_s, lead_v) in modes:
            for f in factors:
                s, v = idm_rollout_arrays(ego.speed, path, lead_s, lead_v, self._pdm.config, speed_factor=f,
                                          front_offset=front, lat_acc_max=LAT_ACC, stop_s=stop_s, times=TIMES2)
                rolled.append((yields, f, s, v))
        scores = self._pdm._score_many(ego, [(path, s, v) for _, _, s, v in rolled], per, fxy, fh, speed, lane_pts,
                                       lane_hw)
        safe = [j for j, sc in enumerate(scores) if sc[0] > 0]  # the long check only where the score is not 0
        crash = dict(zip(safe, self._long_collisions(ego, path, [rolled[j][2] for j in safe], per, fxy, fh)))
        out = []
        for j, ((yields, f, s, v), (mult, ttc, slc, comf, _)) in enumerate(zip(rolled, scores)):
            if mult > 0 and crash[j]:
                mult = 0.0
            out.append((lane, off, f, yields, path, s, v, stop_s, mult, ttc, slc, comf, float(s[-1])))
        return out

    def _context(self, obs: Observation):
        """Perception, prediction and the lane points of the drivable-area check: what every rollout reads.

        Kept for the last observation object (``lane_summaries`` then ``rollout`` of one query read it twice; the
        reference held keeps the identity from being reused)."""
        last = self.__dict__.get("_ctx_memo")
        if last is not None and last[0] is obs:
            return last[1]
        ctx = self._context_of(obs)
        self._ctx_memo = (obs, ctx)
        return ctx

    def _context_of(self, obs: Observation):
        per = self.perceive(obs)
        fxy, fh, speed = self.predict(obs, per)
        ego = obs.ego
        pts, hw = [], []
        for lane in obs.lanes:
            sel = np.linalg.norm(lane.xy - np.asarray(ego.rear_xy)[None], axis=1) < 30.0 + 4.5 * ego.speed
            if sel.any():
                pts.append(lane.xy[sel])
                hw.append(np.full(int(sel.sum()), 0.5 * lane.width))
        lane_pts = np.concatenate(pts) if pts else None
        lane_hw = np.concatenate(hw) if hw else None
        return per, fxy, fh, speed, lane_pts, lane_hw

    def plan(self, obs: Observation) -> SlowDecision:
        per, fxy, fh, speed, lane_pts, lane_hw = self._context(obs)
        factors = tuple(np.round(np.linspace(0.1, 1.0, 3 + 2 * self.budget), 4))
        cache: dict = {}
        rows = []
        for lane, off in self._lane_targets(obs):
            rows += self._evaluate(obs, per, fxy, fh, speed, lane_pts, lane_hw, lane, off, factors, cache)
        best = self._pick(rows)
        step = (factors[1] - factors[0]) if len(factors) > 1 else 0.2
        for _ in range(self.budget):  # refinement: re-search the speed around the best manoeuvre
            step *= 0.5
            f0 = best[2]
            near = tuple(float(np.clip(f0 + d, 0.05, 1.0)) for d in (-step, step))
            rows += self._evaluate(obs, per, fxy, fh, speed, lane_pts, lane_hw, best[0], best[1], near, cache)
            best = self._pick(rows)
        lane, off, f, yields, path, s, v, stop_s, *_ = best
        dec = SlowDecision(lane, off, f, yields, path, s, v, best[-1], stop_s, len(rows))
        dec.intent = _intent(dec, per)
        return dec

    def lane_targets(self, obs: Observation) -> tuple[str, ...]:
        """The lane targets (names from :data:`LANES`) the search considers at this frame, ``route`` first."""
        return tuple(name for name, _ in self._lane_targets(obs))

    def lane_target_offsets(self, obs: Observation) -> dict[str, float]:
        """:meth:`lane_targets` with each target's lateral offset from the route centreline [m] (left +)."""
        return dict(self._lane_targets(obs))

    def lane_summaries(self, obs: Observation) -> dict[str, LaneSummary]:
        """:class:`LaneSummary` of each lane target at this frame (:meth:`lane_targets` order, ``route`` first)."""
        per, fxy, fh, speed, lane_pts, lane_hw = self._context(obs)
        cache: dict = {}
        out = {}
        for lane, off in self._lane_targets(obs):
            rows = self._evaluate(obs, per, fxy, fh, speed, lane_pts, lane_hw, lane, off, (1.0,), cache)
            plain = next(r for r in rows if not r[3])
            crossing = next((r for r in rows if r[3]), None)
            extra = {} if crossing is None else dict(
                yield_reach_m=float(crossing[12]), yield_end_speed=float(crossing[6][-1]), yield_risk=_risk(crossing))
            out[lane] = LaneSummary(float(off), float(plain[12]), float(plain[6][-1]), _risk(plain), **extra)
        return out

    def rollout(self, obs: Observation, lane: str, speed_factor: float, yields: bool, stop: bool = False
                ) -> SlowDecision:
        """The decision of one manoeuvre key, rolled out and scored exactly as :meth:`plan` rolls out its candidates.

        ``lane`` must be one of :meth:`lane_targets`; ``speed_factor`` is clipped to [0.05, 1]; ``yields`` uses the
        anticipating occupancy of crossing traffic where there is any (else the plain one; the flag is kept).
        ``stop``: where the rollout does not come to a stop (< 0.3 m/s at 8 s) by itself, it is rolled out again
        with a stop point at the ego's comfortable braking distance (:data:`STOP_DECEL` [m/s^2], at least
        :data:`STOP_MIN_M` [m]) or the stop line, whichever is nearer. The value is the :meth:`plan` score with
        the progress reference of this manoeuvre's lane at full speed (the one rollout added to rank it).

        Raises:
            ValueError: ``lane`` is not a target at this frame (the message lists the ones that are).
        """
        targets = dict(self._lane_targets(obs))
        if lane not in targets:
            raise ValueError(f"lane target {lane!r} is not available at frame {obs.frame} of {obs.scene_id} "
                             f"(available: {', '.join(targets)})")
        per, fxy, fh, speed, lane_pts, lane_hw = self._context(obs)
        f = float(np.clip(speed_factor, 0.05, 1.0))
        factors = (f,) if f == 1.0 else (f, 1.0)
        cache: dict = {}
        rows = self._evaluate(obs, per, fxy, fh, speed, lane_pts, lane_hw, lane, targets[lane], factors, cache)
        mode = [r for r in rows if r[3] == bool(yields)] or [r for r in rows if not r[3]]
        chosen = next(r for r in mode if r[2] == f)
        if stop and float(chosen[6][-1]) >= 0.3:
            ego = obs.ego
            front = ego.rear_axle_to_center + 0.5 * ego.length  # path arc length [m] of the ego's front
            brake = front + max(STOP_MIN_M, 0.5 * ego.speed ** 2 / STOP_DECEL)
            line = chosen[7]
            stop_at = brake if line is None else min(brake, line)
            forced = self._evaluate(obs, per, fxy, fh, speed, lane_pts, lane_hw, lane, targets[lane], (f,), cache,
                                    stop_at=stop_at)
            chosen = next(r for r in forced if r[3] == chosen[3])
            rows = rows + forced
        ref = self._progress_ref(rows)
        lane_, off, f_, _, path, s, v, stop_s, *_ = chosen
        dec = SlowDecision(lane_, off, f_, bool(yields), path, s, v, self._value(chosen, ref), stop_s, len(rows))
        dec.intent = _intent(dec, per)
        return dec

    @staticmethod
    def _progress_ref(rows) -> float:
        return max(max((r[12] for r in rows if r[8] > 0), default=0.0), 1.0)

    @staticmethod
    def _value(r, ref: float) -> float:
        lane, off, f, yields, path, s, v, stop_s, mult, ttc, slc, comf, prog = r[:13]
        ep = min(1.0, max(prog, 0.0) / ref)
        val = mult * (5 * ep + 5 * ttc + 4 * slc + 2 * comf) / 16.0
        val += 1e-4 * (lane == "route") - 1e-4 * yields + 1e-5 * f  # one sum, added once: as plan() always did
        return float(val)

    @classmethod
    def _pick(cls, rows):
        ref = cls._progress_ref(rows)
        best, best_val = None, -np.inf
        for r in rows:
            val = cls._value(r, ref)
            if val > best_val:
                best, best_val = r, val
        return best[:12] + (float(best_val),)


def encode_decision(dec: SlowDecision, obs: Observation, elapsed_s: float = 0.0) -> np.ndarray:
    """The fixed-size guidance latent [GUIDANCE_DIM] of a decision (see the module docstring for the layout).

    ``elapsed_s`` [s] > 0 re-anchors a decision taken that long ago to ``obs`` (the clock and the ego of now): the
    planned speed and path are read from ``elapsed_s`` on (held at their 8 s values past the plan's end) and the
    stop distance is counted from the ego's current position on the planned path. At 0 it is the latent the slow
    planner answered with."""
    z = np.zeros(GUIDANCE_DIM, np.float32)
    z[LANES.index(dec.lane)] = 1.0
    z[4] = dec.speed_factor
    z[5] = float(dec.yields)
    z[6] = dec.value
    if dec.stop_s is not None:
        stop = dec.stop_s
        if elapsed_s > 0:
            stop -= float(dec.path.project_points(np.asarray(obs.ego.rear_xy, np.float64)[None])[0][0])
        z[7] = float(np.clip(stop, 0.0, 80.0)) / 40.0
        z[8] = 1.0
    t_v = np.arange(1, 17) * 0.5 + elapsed_s
    z[9:25] = np.interp(t_v, TIMES2, dec.v) / 10.0
    xy, _ = dec.path.at(np.interp(np.arange(1, 8) * 1.0 + elapsed_s, TIMES2, dec.s))
    lat = project_many(obs.route_xy, obs.route_s, xy)[1]  # project() of each point
    z[25:32] = lat / 3.5
    return z


def _intent(dec: SlowDecision, per) -> str:
    lane = {"route": "follow the route lane", "hold": "hold the current lane", "left": "change to the left lane",
            "right": "change to the right lane"}[dec.lane]
    v_end = float(dec.v[-1])
    v0 = float(dec.v[0])
    speed = "keep speed" if abs(v_end - v0) < 1.0 else ("speed up" if v_end > v0 else "slow down")
    if v_end < 0.3:
        speed = "come to a stop"
    parts = [lane, f"{speed} ({v0:.1f} -> {v_end:.1f} m/s, factor {dec.speed_factor:.2f})"]
    if dec.yields:
        parts.append("yield to crossing traffic")
    if dec.stop_s is not None:
        parts.append(f"stop line in {dec.stop_s:.0f} m")
    parts.append(f"{per.n} agents seen, {per.occluded} occluded")
    return "; ".join(parts)


class _LongAgents:
    """The predicted agents at the long-collision steps, with the box parts of
    :func:`~asscg.adapters.nuplan_like.metrics.geometry.oriented_boxes_overlap`."""

    def __init__(self, ax, ah, length, width):
        self.ax = ax
        self.cb, self.sb = np.cos(ah), np.sin(ah)
        self.lb, self.wb = np.asarray(length[:, None], float) / 2, np.asarray(width[:, None], float) / 2
        self.finite = (np.isfinite(self.cb).all(1) & np.isfinite(self.sb).all(1) & np.isfinite(self.lb[:, 0])
                       & np.isfinite(self.wb[:, 0]))
        self.radius = np.sqrt(self.lb[:, 0] ** 2 + self.wb[:, 0] ** 2)


class SlowPlannerTimer:
    """Wraps a planner's ``plan`` + ``encode_decision`` and measures its compute time [s]."""

    def __init__(self, planner: DeliberativePlanner):
        self.planner = planner

    def __call__(self, obs: Observation) -> tuple[np.ndarray, str, float, SlowDecision]:
        t0 = time.perf_counter()
        dec = self.planner.plan(obs)
        z = encode_decision(dec, obs)
        return z, dec.intent, time.perf_counter() - t0, dec
