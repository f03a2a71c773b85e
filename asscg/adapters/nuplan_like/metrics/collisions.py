"""no_ego_at_fault_collisions (devkit ``no_ego_at_fault_collisions.py``, ``collision_utils.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .common import MetricResult, ensure_context
from .context import RouteContext
from .geometry import oriented_boxes_overlap, relative_angle, segment_intersects_box

STOPPED_SPEED_THRESHOLD = 5e-2  # [m/s] devkit _get_collision_type / is_track_stopped
# devkit yaml: max_violation_threshold_{vru, vehicle, object} = 0, 0, 1
GROUP_THRESHOLDS = {"vru": 0, "vehicle": 0, "object": 1}
KIND_GROUP = {"pedestrian": "vru", "bicycle": "vru", "vehicle": "vehicle", "static": "object"}

STOPPED_EGO = "stopped_ego_collision"
STOPPED_TRACK = "stopped_track_collision"
ACTIVE_REAR = "active_rear_collision"
ACTIVE_FRONT = "active_front_collision"
ACTIVE_LATERAL = "active_lateral_collision"


@dataclass(frozen=True)
class Collision:
    """The first frame at which the ego box intersects a track (each track is counted once).

    Attributes:
        frame: frame index t.
        time_s: its timestamp [s].
        track_id: the track's id.
        kind: the track's class ("vehicle", "pedestrian", "bicycle", "static").
        collision_type: one of the ``*_collision`` names above, classified in the devkit's order.
        at_fault: whether the devkit counts it against the ego.
        ego_delta_v: collision energy proxy [m/s] (devkit ``ego_delta_v_collision``, 2000 kg each; not scored).
    """

    frame: int
    time_s: float
    track_id: str
    kind: str
    collision_type: str
    at_fault: bool
    ego_delta_v: float


def collision_group_score(counts: dict[str, int]) -> float:
    """devkit ``compute_score``: 1 without at-fault collisions, else prod_g max(0, 1 - n_g / (thr_g + 1))."""
    if sum(counts.values()) == 0:
        return 1.0
    return float(np.prod([max(0.0, 1.0 - counts.get(g, 0) / (thr + 1)) for g, thr in GROUP_THRESHOLDS.items()]))


def find_collisions(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None = None) -> list[Collision]:
    """All first-contact collisions of the episode, classified and marked at fault or not, by frame."""
    ego, agents = states.ego, states.agents
    if agents.n_tracks == 0:
        return []
    ctx = ensure_context(states, lane_map, ctx)
    ego_box = ctx.corners  # [T, 4, 2]
    hit = oriented_boxes_overlap(ego.center_xy[:, None], ego.heading[:, None], ego.length, ego.width,
                                 agents.center_xy, agents.heading, agents.length[None], agents.width[None])
    hit &= agents.present
    first = np.where(hit.any(axis=0), hit.argmax(axis=0), -1)
    ego_speed, agent_speed = ego.speed, agents.speed
    out = []
    for m in np.flatnonzero(first >= 0):
        t = int(first[m])
        # devkit _get_collision_type, in this order.
        if ego_speed[t] <= STOPPED_SPEED_THRESHOLD:
            ctype = STOPPED_EGO
        elif agents.is_static[m] or agent_speed[t, m] <= STOPPED_SPEED_THRESHOLD:
            ctype = STOPPED_TRACK
        elif relative_angle(ego.rear_axle_xy[t], ego.heading[t], agents.center_xy[t, m]) > np.deg2rad(150.0):
            ctype = ACTIVE_REAR
        elif segment_intersects_box(ego_box[t, 0], ego_box[t, 3], agents.corners()[t, m]):
            ctype = ACTIVE_FRONT
        else:
            ctype = ACTIVE_LATERAL
        # devkit _classify_at_fault_collisions: front and stopped-track always; lateral only when the corners are
        # not all in common or connected lanes (mid lane change, or off the lanes).
        at_fault = ctype in (ACTIVE_FRONT, STOPPED_TRACK) or (
            ctype == ACTIVE_LATERAL and not ctx.in_common_or_connected[t]
        )
        ve, va = ego_speed[t], agent_speed[t, m]
        dv = 0.5 * float(np.sqrt(max(ve**2 + va**2 - 2 * ve * va * np.cos(ego.heading[t] - agents.heading[t, m]),
                                     0.0)))
        out.append(Collision(t, float(ego.time_s[t]), str(agents.ids[m]), str(agents.kind[m]), ctype, at_fault, dv))
    return sorted(out, key=lambda c: (c.frame, c.track_id))


def no_ego_at_fault_collisions(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None = None,
                               collisions: list[Collision] | None = None) -> MetricResult:
    """Score in {0, 0.5, 1}-ish products by object group; per_frame[t] counts collisions up to frame t.

    Details: ``collisions`` (all, typed), ``at_fault_frames`` (frames with an at-fault collision).
    """
    if collisions is None:
        collisions = find_collisions(states, lane_map, ctx)
    t_total = states.n_frames
    counts = {g: np.zeros(t_total, dtype=np.int64) for g in GROUP_THRESHOLDS}
    for c in collisions:
        if c.at_fault:
            counts[KIND_GROUP[c.kind]][c.frame] += 1
    cum = {g: np.cumsum(v) for g, v in counts.items()}
    per_frame = np.ones(t_total)
    for g, thr in GROUP_THRESHOLDS.items():
        per_frame *= np.maximum(0.0, 1.0 - cum[g] / (thr + 1))
    at_fault_frames = sorted({c.frame for c in collisions if c.at_fault})
    final = {g: int(v[-1]) for g, v in cum.items()}
    return MetricResult(collision_group_score(final), per_frame,
                        {"collisions": list(collisions), "at_fault_frames": at_fault_frames, "at_fault_counts": final})
