"""time_to_collision_within_bound (devkit ``time_to_collision_within_bound.py``; yaml ``time_step_size: 0.1``,
``time_horizon: 3.0``, ``least_min_ttc: 0.95``)."""

from __future__ import annotations

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .collisions import Collision, find_collisions
from .common import MetricResult, ensure_context
from .context import RouteContext
from .geometry import oriented_boxes_overlap, relative_angle

TIME_STEP_S = 0.1  # [s]
TIME_HORIZON_S = 3.0  # [s]
LEAST_MIN_TTC_S = 0.95  # [s]
STOPPED_SPEED_THRESHOLD = 5e-3  # [m/s] (compute_time_to_collision default)
AHEAD_DEG, BEHIND_DEG = 30.0, 150.0


def time_to_collision(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None = None,
                      collisions: list[Collision] | None = None) -> np.ndarray:
    """[T] TTC per frame [s]: 0 at an at-fault collision frame, inf without a projected collision.

    devkit: tracks count when not collided before or at this frame and either ahead (angle from the rear-axle
    heading < 30 deg) or, when the ego is not in common/connected lanes or its rear axle is in an intersection,
    not behind (<= 150 deg). With no such track or ego speed <= 5e-3 m/s, TTC is inf. Tracks whose 3 s
    elongated box misses the ego's are dropped; ego and tracks then move at constant speed along their heading
    for t in ``np.arange(0.1, 3.0, 0.1)`` and TTC is the first t with an intersection.
    """
    ctx = ensure_context(states, lane_map, ctx)
    if collisions is None:
        collisions = find_collisions(states, lane_map, ctx)
    ego, agents = states.ego, states.agents
    t_total, m_total = ego.n_frames, agents.n_tracks
    ttc = np.full(t_total, np.inf)
    ego_speed = ego.speed
    if m_total:
        index = {track_id: i for i, track_id in enumerate(agents.ids.tolist())}
        collided_from = np.full(m_total, t_total)
        for c in collisions:
            collided_from[index[c.track_id]] = min(collided_from[index[c.track_id]], c.frame)
        angle = relative_angle(ego.rear_axle_xy[:, None], ego.heading[:, None], agents.center_xy)  # [T, M]
        lateral_ok = (~ctx.in_common_or_connected | ctx.rear_axle_in_intersection)[:, None]
        considered = (agents.present & (np.arange(t_total)[:, None] < collided_from[None])
                      & ((angle < np.deg2rad(AHEAD_DEG)) | (lateral_ok & (angle <= np.deg2rad(BEHIND_DEG)))))
        moving = ego_speed > STOPPED_SPEED_THRESHOLD
        tt, mm = np.nonzero(considered & moving[:, None])
        if tt.size:
            ttc_pairs = _pair_ttc(states, tt, mm)
            np.minimum.at(ttc, tt, ttc_pairs)
    for c in collisions:
        if c.at_fault:
            ttc[c.frame] = 0.0
    return ttc


def _pair_ttc(states: EpisodeStates, tt: np.ndarray, mm: np.ndarray) -> np.ndarray:
    """TTC [s] of each (frame, track) pair, inf without an intersection within the horizon."""
    ego, agents = states.ego, states.agents
    n_steps = TIME_HORIZON_S / TIME_STEP_S
    ego_v = ego.speed[tt]
    ego_d = np.stack([np.cos(ego.heading[tt]), np.sin(ego.heading[tt])], -1) * (ego_v * TIME_STEP_S)[:, None]
    trk_h = agents.heading[tt, mm]
    trk_v = agents.speed[tt, mm]  # 0 for static objects
    trk_d = np.stack([np.cos(trk_h), np.sin(trk_h)], -1) * (trk_v * TIME_STEP_S)[:, None]
    ego_c, trk_c = ego.center_xy[tt], agents.center_xy[tt, mm]
    ego_len, trk_len = ego.length, agents.length[mm]
    # devkit _get_relevant_tracks: boxes elongated over the horizon, centred half-way
    relevant = np.flatnonzero(oriented_boxes_overlap(
        ego_c + n_steps / 2 * ego_d, ego.heading[tt], ego_len + np.hypot(*(ego_d * n_steps).T), ego.width,
        trk_c + n_steps / 2 * trk_d, trk_h, trk_len + np.hypot(*(trk_d * n_steps).T), agents.width[mm]))
    out = np.full(len(tt), np.inf)
    if relevant.size == 0:
        return out
    times = np.arange(TIME_STEP_S, TIME_HORIZON_S, TIME_STEP_S)  # 0.1 .. 2.9
    k = np.arange(1, len(times) + 1)[None, :, None]  # displacements accumulate one step per iteration
    r = relevant
    hit = oriented_boxes_overlap(  # [R, K]
        ego_c[r][:, None] + k * ego_d[r][:, None], ego.heading[tt[r]][:, None], ego_len, ego.width,
        trk_c[r][:, None] + k * trk_d[r][:, None], trk_h[r][:, None], trk_len[r][:, None], agents.width[mm[r]][:, None])
    out[r] = np.where(hit.any(axis=1), times[hit.argmax(axis=1)], np.inf)
    return out


def time_to_collision_within_bound(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None = None,
                                   collisions: list[Collision] | None = None) -> MetricResult:
    """1 if TTC > 0.95 s at every frame, else 0; per_frame[t] covers frames 0..t. Details: ``ttc`` [T] [s]."""
    ttc = time_to_collision(states, lane_map, ctx, collisions)
    per_frame = np.minimum.accumulate((ttc > LEAST_MIN_TTC_S).astype(float))
    return MetricResult(float(per_frame[-1]), per_frame, {"ttc": ttc})
