"""The scene as text: a deterministic, compact rendering of a nuplan_like :class:`Observation`.

Distances are metres, speeds m/s, angles degrees, all rounded (integers, speeds to 0.1 m/s) so equal scenes give
equal prompts and a small tokenizer covers them. Positions of agents, lights and crosswalks are in the route
frame: ``s`` = arc length along the route from the ego's projection (ahead +), ``d`` = lateral offset from the
route centreline (left +). Example::

    frame 40 t=4.0s
    ego v=10.8 a=-1.2 limit=13.4 d=-0.3
    targets route=+0 left=+4
    route 25m:+0 50m:+0 100m:+12 limit=13.4
    lights red s=23 d=0
    crosswalks s=31
    lane route lead s=+23 v=8.1 rear s=-18 v=8.8 plan reach=61 end=7.9 risk=none
    lane left lead none rear s=-19 v=17.5 plan reach=98 end=13.4 risk=close
    agents 9
    car s=+23 d=+0 v=8.1 h=+0
    ped s=+30 d=-5 v=1.2 h=+90

``targets`` lists the lane targets (:data:`~asscg.adapters.nuplan_like.fastslow.slow_planner.LANES`) available at
this frame with their lateral offsets; each target's ``lane`` line names the nearest vehicle ahead of the ego
(``lead``) and behind it (``rear``) within :data:`LANE_HALF_WIDTH_M` of that offset and :data:`AGENT_RANGE_M` of
the ego, the gaps the planner's search weighs against each other, then the target's full-speed plan as the slow
stack's own perception and prediction see it (:class:`~asscg.adapters.nuplan_like.fastslow.slow_planner.LaneSummary`:
``plan reach`` [m] covered in 8 s, ``end`` speed at 8 s, ``risk`` none / close / unsafe; a ``yield`` plan the same
way where crossing traffic occupies the lane). These are what the slow stack perceives (range noise, occlusion),
not the noise-free observation the other lines render; the model still decides the lane, speed, yield and stop.
Agents are the :data:`MAX_AGENTS` nearest
within :data:`AGENT_RANGE_M`, nearest first (``car``: vehicle up to :data:`LONG_VEHICLE_M`, ``truck``: longer,
``ped``: pedestrian, ``cyc``: anything else), with their heading relative to the route's heading at their position.
The scenario type is not in it: a slow planner reads the scene, not the benchmark's label of it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ..fastslow.slow_planner import RISKS, LaneSummary
from ..world.observation import Observation, project_many

MAX_AGENTS = 8
AGENT_RANGE_M = 60.0
LIGHT_RANGE_M = 80.0
CROSSWALK_RANGE_M = 60.0
LONG_VEHICLE_M = 7.5
LANE_HALF_WIDTH_M = 2.0
PROMPT_VERSION = 4
"""Bump when :func:`render_prompt` or the grammar change what they write: it keys the distillation data and a
driving LM records the version it was trained on (1: the first line also named the scenario type; 2: without it;
3: the targets' offsets and per-target lead and rear vehicles; 4: each target's full-speed plan summary)."""
ROUTE_LOOKAHEAD_M = (25.0, 50.0, 100.0)

SYSTEM_PROMPT = (
    "You are the slow planner of an automated car. Read the scene and answer with one JSON object and nothing "
    'else: {"lane": one of the listed targets (route = follow the route lane, hold = keep the current lane, '
    'left / right = change lane), "speed_factor": fraction of the speed limit to aim for (0.05 to 1), '
    '"yield": true to yield to crossing traffic, "stop": true if the car must come to a stop within 8 s, '
    '"reason": a few words}. Units: metres, m/s, degrees; s = distance along the route ahead, d = offset to the '
    "left of the route centreline. Each lane line ends with that lane's full-speed plan as perception sees it: "
    "the distance it reaches in 8 s, its speed at 8 s and its risk (none, close, unsafe); a yield plan likewise "
    "where crossing traffic occupies the lane.")


def _num(x: float) -> str:
    return str(int(round(float(x))))


def _signed(x: float) -> str:
    v = int(round(float(x)))
    return f"+{v}" if v >= 0 else str(v)


def _speed(x: float) -> str:
    return f"{float(x):.1f}"


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return np.degrees((np.asarray(a, np.float64) + np.pi) % (2 * np.pi) - np.pi)


def _kind(kind: str, length: float) -> str:
    if kind == "vehicle":
        return "truck" if length > LONG_VEHICLE_M else "car"
    if kind == "pedestrian":
        return "ped"
    return "cyc"


def _gap(s: np.ndarray, v: np.ndarray, ahead: bool) -> str:
    sel = s > 0 if ahead else s < 0
    if not sel.any():
        return "none"
    i = np.flatnonzero(sel)[np.argmin(np.abs(s[sel]))]
    return f"s={_signed(s[i])} v={_speed(v[i])}"


def _plan(summary: LaneSummary) -> str:
    text = f"plan reach={_num(summary.reach_m)} end={_speed(summary.end_speed)} risk={summary.risk}"
    if summary.yield_reach_m is not None:
        text += f" yield reach={_num(summary.yield_reach_m)} end={_speed(summary.yield_end_speed)} " \
                f"risk={summary.yield_risk}"
    return text


def render_prompt(obs: Observation, lanes: Mapping[str, LaneSummary]) -> str:
    """The prompt of ``obs`` (see the module docstring).

    Args:
        lanes: the lane targets available at this frame, in the planner's order (``route`` first), each with its
            :class:`LaneSummary` (``DeliberativePlanner.lane_summaries(obs)``).
    """
    if not isinstance(lanes, Mapping) or not all(isinstance(v, LaneSummary) for v in lanes.values()):
        raise TypeError("render_prompt: lanes must map each lane target to its LaneSummary, e.g. "
                        "DeliberativePlanner.lane_summaries(obs)")
    bad = [f"{name}: {v.risk!r}" for name, v in lanes.items() if v.risk not in RISKS
           or (v.yield_risk is not None and v.yield_risk not in RISKS)]
    if bad:
        raise ValueError(f"render_prompt: lane risk must be one of {RISKS}; got {', '.join(bad)}")
    targets = {name: v.offset_m for name, v in lanes.items()}
    rs, rxy, rh = obs.route_s, obs.route_xy, obs.route_heading
    ego = obs.ego
    s0, d0, _ = project_many(rxy, rs, np.asarray(ego.rear_xy, np.float64)[None])
    h0 = float(np.interp(float(s0[0]), rs, rh))
    accel = float(np.dot(ego.acceleration_xy, [np.cos(ego.heading), np.sin(ego.heading)]))
    lines = [f"frame {obs.frame} t={obs.time_s:.1f}s",
             f"ego v={_speed(ego.speed)} a={_speed(accel)} limit={_speed(obs.speed_limit)} d={_speed(d0[0])}",
             "targets " + " ".join(f"{name}={_signed(off)}" for name, off in targets.items())]
    route = []
    for ahead in ROUTE_LOOKAHEAD_M:
        if ahead <= rs[-1]:
            dh = float(_wrap_deg(np.interp(ahead, rs, rh) - h0))
            route.append(f"{_num(ahead)}m:{_signed(dh)}")
    limit_ahead = float(np.min(obs.route_speed_limit[(rs >= 0) & (rs <= 100.0)])) if np.any((rs >= 0) & (rs <= 100.0)) \
        else float(obs.speed_limit)
    lines.append("route " + " ".join(route) + f" limit={_speed(limit_ahead)}")
    lights = []
    if obs.lights:
        pts = np.stack([np.asarray(lt.stop_xy, np.float64) for lt in obs.lights])
        ls, ld, _ = project_many(rxy, rs, pts)
        order = np.argsort(ls, kind="stable")
        for i in order:
            if 0.0 <= ls[i] <= LIGHT_RANGE_M and abs(ld[i]) <= 2.0:
                lights.append(f"{obs.lights[i].state} s={_num(ls[i])} d={_num(ld[i])}")
    lines.append("lights " + ("; ".join(lights) if lights else "none"))
    walks = []
    if obs.crosswalks:
        ctr = np.stack([np.asarray(c, np.float64).mean(axis=0) for c in obs.crosswalks])
        cs, cd, _ = project_many(rxy, rs, ctr)
        for i in np.argsort(cs, kind="stable"):
            if 0.0 <= cs[i] <= CROSSWALK_RANGE_M and abs(cd[i]) <= 8.0:
                walks.append(f"s={_num(cs[i])}")
    lines.append("crosswalks " + (" ".join(walks) if walks else "none"))
    ag = obs.agents
    rows = []
    gaps = {name: ("none", "none") for name in targets}
    xy = np.asarray(ag.xy, np.float64).reshape(-1, 2)
    dist = np.linalg.norm(xy - np.asarray(ego.center_xy, np.float64)[None], axis=1)
    in_range = np.flatnonzero(dist < AGENT_RANGE_M)
    if in_range.size:
        a_s, a_d, _ = project_many(rxy, rs, xy[in_range])
        rel_s = a_s - s0[0]
        speed = np.linalg.norm(np.asarray(ag.velocity, np.float64)[in_range], axis=1)
        dh = _wrap_deg(np.asarray(ag.heading, np.float64)[in_range] - np.interp(a_s, rs, rh))
        for j in np.argsort(dist[in_range], kind="stable")[:MAX_AGENTS]:
            i = in_range[j]
            rows.append(f"{_kind(ag.kind[i], float(ag.length[i]))} s={_signed(rel_s[j])} "
                        f"d={_signed(a_d[j])} v={_speed(speed[j])} h={_signed(dh[j])}")
        vehicle = np.asarray([ag.kind[i] != "pedestrian" for i in in_range])
        for name, off in targets.items():
            inside = vehicle & (np.abs(a_d - off) < LANE_HALF_WIDTH_M)
            gaps[name] = (_gap(rel_s[inside], speed[inside], True), _gap(rel_s[inside], speed[inside], False))
    lines += [f"lane {name} lead {lead} rear {rear} {_plan(lanes[name])}" for name, (lead, rear) in gaps.items()]
    lines.append(f"agents {len(rows)}")
    lines += rows
    return "\n".join(lines)


def messages(obs: Observation, lanes: Mapping[str, LaneSummary]) -> list[dict]:
    """The chat messages of one query: the system prompt (task and grammar) and the scene."""
    return [{"role": "system", "content": SYSTEM_PROMPT}, {"role": "user", "content": render_prompt(obs, lanes)}]
