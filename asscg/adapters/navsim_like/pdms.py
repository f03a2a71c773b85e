"""PDMS exactly as NAVSIM v1.1 computes it, vectorised over the proposals of a scene.

Per scene, proposal 0 is the PDM-Closed reference trajectory and the others are the trajectories being scored
(as NAVSIM stacks [PDM-Closed, prediction]); all are simulated (``simulate``) into 41 states and scored:

- ego areas per state from the 4 footprint corners and the centre: NON_DRIVABLE (a corner in no lane and no
  intersection polygon), MULTIPLE_LANES (>1 lane holds a corner and no lane holds all 4), in intersection;
- NC (0 / 0.5 / 1): first overlap of each track decides (nuPlan collision typing: stopped ego <= 0.05 m/s and
  rear collisions are not at fault; stopped track and front-bumper collisions are; lateral ones only when the
  ego straddles lanes or leaves the drivable area; non-agent objects give 0.5); tracks overlapping at t = 0 and
  non-at-fault tracks are ignored afterwards;
- DAC (0 / 1): 0 if NON_DRIVABLE at any state;
- TTC (0 / 1): the footprint projected at constant speed and heading by 0, 0.3, 0.6, 0.9 s against the tracks
  at t + delta; skipped when the ego is slower than 5e-3 m/s and for tracks already collided; 0 if the track is
  ahead (bearing < 30 deg) or the ego is in multiple lanes / non-drivable / an intersection and the track is not
  behind (> 150 deg); otherwise the track joins the ignore list;
- EP: progress of the centre along the PDM-Closed centreline (route), clipped >= 0, divided by the largest
  NC*DAC-masked progress of the proposals if that exceeds 5 m, else 1;
- C (0 / 1): the six comfort bounds on Savitzky-Golay filtered signals (acceleration window 41 as in v1.1);
  lateral acceleration is the bicycle state's, i.e. 0;
- ``PDMS = NC * DAC * (5 EP + 5 TTC + 2 C) / 12`` per proposal, scaled to 0-100.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from asscg.adapters.nuplan_like.metrics.comfort import BOUNDS
from asscg.adapters.nuplan_like.metrics.geometry import oriented_boxes_overlap, relative_angle, segment_intersects_box
from asscg.adapters.nuplan_like.world import Lane, LaneMap

from .scene import HIST, KIND_PEDESTRIAN, KIND_VEHICLE, Scene
from .simulate import DT, LENGTH, N_SIM, REAR_TO_CENTER, WIDTH, SimStates, check_poses, simulate

STOPPED_EGO = 0.05  # [m/s] collision typing
STOPPED_TRACK = 0.05
TTC_MIN_SPEED = 5e-3
TTC_STEPS = (0, 3, 6, 9)  # np.arange(0, 10, 3) x 0.1 s
PROGRESS_THRESHOLD = 5.0  # [m]
AHEAD_DEG, BEHIND_DEG = 30.0, 150.0
ACCEL_WINDOW_V11 = 41
# Lane areas here are 1 m polylines with a half-width (not the map's true polygons); their chord error on curves
# and at road edges is absorbed by the same 0.3 m tolerance the nuplan_like drivable-area metric uses.
DRIVABLE_TOLERANCE = 0.3  # [m]
WEIGHTS = {"ep": 5.0, "ttc": 5.0, "comfort": 2.0}
COMPONENTS = ("nc", "dac", "ttc", "comfort", "ep")


@dataclass
class PDMSResult:
    """Per-proposal sub-metrics [N] and scores [N] (0-100)."""

    nc: np.ndarray
    dac: np.ndarray
    ttc: np.ndarray
    comfort: np.ndarray
    ep: np.ndarray
    progress: np.ndarray
    score: np.ndarray

    def row(self, i: int) -> dict[str, float]:
        return {k: float(getattr(self, k)[i]) for k in COMPONENTS}


def scene_lane_map(scene: Scene) -> LaneMap:
    """The scene's lanes (and intersection polygon) as a nuplan_like ``LaneMap``."""
    import json

    meta = json.loads(scene.lane_meta)
    ids = set(meta["ids"])
    lanes = []
    for i, (lid, xy, width, flags) in enumerate(scene.lanes()):
        keep = np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6])
        lanes.append(Lane(lane_id=lid, centerline=xy[keep], width=width, speed_limit=float(scene.lane_speed_limit[i]),
                          successors=tuple(s for s in meta["successors"][i] if s in ids), is_connector=bool(flags[0]),
                          in_intersection=bool(flags[1]), left_id=meta["left"][i], right_id=meta["right"][i]))
    polys = (scene.junction,) if len(scene.junction) else ()
    return LaneMap(tuple(lanes), drivable_polygons=polys, intersection_polygons=polys)


def _corners(center, heading):
    """[..., 4, 2] footprint corners: front-left, front-right, rear-right, rear-left."""
    d = np.stack([np.cos(heading), np.sin(heading)], -1)
    n = np.stack([-d[..., 1], d[..., 0]], -1)
    hl, hw = LENGTH / 2, WIDTH / 2
    return np.stack([center + hl * d + hw * n, center + hl * d - hw * n, center - hl * d - hw * n,
                     center - hl * d + hw * n], -2)


def ego_areas(lane_map: LaneMap, center: np.ndarray, heading: np.ndarray):
    """(multiple_lanes, non_drivable, in_intersection), each [N, T] bool."""
    shp = center.shape[:-1]
    corners = _corners(center, heading).reshape(-1, 2)
    dist = lane_map.lane_distances(corners, max_distance=2.0)  # [P, L]
    inside = (dist <= 1e-9).reshape(*shp, 4, -1)
    lanes_hit = inside.any(-2)  # [N, T, L]
    all_in_one = inside.all(-2).any(-1)
    multiple = (lanes_hit.sum(-1) > 1) & ~all_in_one
    drivable = lane_map.distance_to_drivable(corners, lane_dist=dist) <= DRIVABLE_TOLERANCE
    non_drivable = ~drivable.reshape(*shp, 4).all(-1)
    inter = lane_map.in_intersection(center.reshape(-1, 2)).reshape(shp)
    return multiple, non_drivable, inter


@lru_cache(maxsize=8)
def _sg_matrix(n: int, window: int, poly: int, deriv: int) -> np.ndarray:
    return savgol_filter(np.eye(n), min(window, n), poly, deriv=deriv, axis=0)


def comfort(states: SimStates) -> np.ndarray:
    """[N] 1.0 where all six comfort checks hold at every state (strict bounds), else 0.0."""
    n = states.speed.shape[1]
    acc_f = states.accel @ _sg_matrix(n, ACCEL_WINDOW_V11, 2, 0).T
    lat_f = np.zeros_like(acc_f)  # the bicycle state's lateral acceleration is 0 in v1.1
    jerk_m = _sg_matrix(n, 15, 2, 1)
    jerk = np.abs(acc_f) @ jerk_m.T / DT
    lon_jerk = acc_f @ jerk_m.T / DT
    yaw = np.unwrap(states.heading, axis=1)
    yaw_rate = yaw @ _sg_matrix(n, 5, 2, 1).T / DT
    yaw_acc = yaw @ _sg_matrix(n, 5, 3, 2).T / DT ** 2
    ok = np.ones(acc_f.shape[0], bool)
    for name, sig in (("lon_acceleration", acc_f), ("lat_acceleration", lat_f), ("jerk", jerk),
                      ("lon_jerk", lon_jerk), ("yaw_rate", yaw_rate), ("yaw_acceleration", yaw_acc)):
        lo, hi = BOUNDS[name]
        sig = np.round(sig, 8)
        ok &= np.all((sig > lo) & (sig < hi), axis=1)
    return ok.astype(float)


def _agent_boxes(scene: Scene, steps: np.ndarray):
    """Agent centres [M, K, 2], headings [M, K] and speeds [M, K] at scene steps t0 + k*0.1 s."""
    idx = HIST + steps
    return (scene.agent_xy[:, idx], scene.agent_heading[:, idx],
            np.linalg.norm(scene.agent_velocity[:, idx], axis=-1))


def no_at_fault_collisions(scene: Scene, states: SimStates, multiple, non_drivable):
    """(NC [N], collided [N, M] bool: tracks the ego touched, for TTC's ignore list)."""
    n, t = states.speed.shape
    m = scene.n_agents
    if m == 0:
        return np.ones(n), np.zeros((n, 0), bool)
    steps = np.arange(t)
    a_xy, a_h, a_v = _agent_boxes(scene, steps)
    center = states.center()
    over = oriented_boxes_overlap(center[:, :, None], states.heading[:, :, None], LENGTH, WIDTH,
                                  a_xy.transpose(1, 0, 2)[None], a_h.T[None], scene.agent_length[None, None],
                                  scene.agent_width[None, None])  # [N, T, M]
    initial = over[:, 0, :]  # tracks already in collision at t = 0 are skipped
    nc = np.ones(n)
    hit = over.any(1) & ~initial
    for i, j in zip(*np.nonzero(hit)):
        k = int(np.argmax(over[i, :, j] & ~initial[i, j]))
        ego_xy = np.array([states.x[i, k], states.y[i, k]])
        if states.speed[i, k] <= STOPPED_EGO:
            continue
        at_fault = False
        if a_v[j, k] <= STOPPED_TRACK:
            at_fault = True
        elif np.degrees(abs(relative_angle(ego_xy, states.heading[i, k], a_xy[j, k]))) > BEHIND_DEG:
            at_fault = False  # active rear collision
        else:
            c = _corners(center[i, k], states.heading[i, k])
            box = _box(a_xy[j, k], a_h[j, k], scene.agent_length[j], scene.agent_width[j])
            front = bool(segment_intersects_box(c[0], c[1], box))
            at_fault = front or bool(multiple[i, k] or non_drivable[i, k])
        if at_fault:
            agent = scene.agent_kind[j] in (KIND_VEHICLE, KIND_PEDESTRIAN)
            nc[i] = min(nc[i], 0.0 if agent else 0.5)
    return nc, over.any(1)


def _box(xy, heading, length, width) -> np.ndarray:
    d = np.array([np.cos(heading), np.sin(heading)])
    nrm = np.array([-d[1], d[0]])
    hl, hw = length / 2, width / 2
    return np.array([xy + hl * d + hw * nrm, xy + hl * d - hw * nrm, xy - hl * d - hw * nrm, xy - hl * d + hw * nrm])


def time_to_collision(scene: Scene, states: SimStates, collided, multiple, non_drivable, inter) -> np.ndarray:
    """[N] TTC within bound (see the module docstring)."""
    n, t = states.speed.shape
    m = scene.n_agents
    ttc = np.ones(n)
    if m == 0:
        return ttc
    center = states.center()
    d = np.stack([np.cos(states.heading), np.sin(states.heading)], -1)
    events = []
    for delta in TTC_STEPS:
        proj = center + (states.speed * delta * DT)[..., None] * d  # [N, T, 2]
        a_xy, a_h, _ = _agent_boxes(scene, np.arange(t) + delta)
        ov = oriented_boxes_overlap(proj[:, :, None], states.heading[:, :, None], LENGTH, WIDTH,
                                    a_xy.transpose(1, 0, 2)[None], a_h.T[None], scene.agent_length[None, None],
                                    scene.agent_width[None, None])  # [N, T, M]
        events.append(ov)
    ev = np.stack(events, 2)  # [N, T, D, M], ordered by (time, delta)
    ev &= (states.speed >= TTC_MIN_SPEED)[:, :, None, None]
    ev &= ~collided[:, None, None, :]
    flat = ev.reshape(n, -1, m)
    for i, j in zip(*np.nonzero(flat.any(1))):
        first = int(np.argmax(flat[i, :, j]))
        k, di = divmod(first, len(TTC_STEPS))
        a_xy, _, _ = _agent_boxes(scene, np.array([k + TTC_STEPS[di]]))
        ego_xy = np.array([states.x[i, k], states.y[i, k]])
        ang = np.degrees(abs(relative_angle(ego_xy, states.heading[i, k], a_xy[j, 0])))
        risky = multiple[i, k] or non_drivable[i, k] or inter[i, k]
        if ang < AHEAD_DEG or (risky and ang <= BEHIND_DEG):
            ttc[i] = 0.0
    return ttc


def route_progress(scene: Scene, center: np.ndarray) -> np.ndarray:
    """[N] progress [m] of the centre along the route from the first to the last state, clipped >= 0."""
    r = scene.route_xy
    seg = np.diff(r, axis=0)
    s_nodes = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    l2 = np.maximum((seg ** 2).sum(1), 1e-12)

    def proj(p):  # [N, 2] -> [N]
        rel = p[:, None, :] - r[None, :-1]
        u = np.clip((rel * seg[None]).sum(-1) / l2[None], 0.0, 1.0)
        dist = np.linalg.norm(rel - u[..., None] * seg[None], axis=-1)
        k = dist.argmin(1)
        return s_nodes[k] + u[np.arange(len(k)), k] * np.sqrt(l2[k])

    return np.maximum(proj(center[:, -1]) - proj(center[:, 0]), 0.0)


def score_proposals(scene: Scene, poses, lane_map: LaneMap | None = None) -> PDMSResult:
    """Score [N, 8, 3] proposals together (EP normalised over all of them; pass PDM-Closed as proposal 0)."""
    poses = check_poses(poses, where=f"scene {scene.scene_id}: trajectory")
    lane_map = lane_map or scene_lane_map(scene)
    states = simulate(poses, scene.speed, float(scene.ego_acceleration[0]), scene.ego_steering)
    center = states.center()
    multiple, non_drivable, inter = ego_areas(lane_map, center, states.heading)
    dac = (~non_drivable.any(1)).astype(float)
    nc, collided = no_at_fault_collisions(scene, states, multiple, non_drivable)
    ttc = time_to_collision(scene, states, collided, multiple, non_drivable, inter)
    comf = comfort(states)
    prog = route_progress(scene, center)
    mult = nc * dac
    masked = prog * mult
    best = masked.max() if len(masked) else 0.0
    ep = masked / best if best > PROGRESS_THRESHOLD else np.ones_like(prog)
    score = 100.0 * mult * (WEIGHTS["ep"] * ep + WEIGHTS["ttc"] * ttc + WEIGHTS["comfort"] * comf) / 12.0
    return PDMSResult(nc, dac, ttc, comf, ep, prog, score)


__all__ = ["PDMSResult", "score_proposals", "scene_lane_map", "comfort", "ego_areas", "COMPONENTS", "N_SIM",
           "REAR_TO_CENTER"]
