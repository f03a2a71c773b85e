"""ego_progress_along_expert_route and ego_is_making_progress (devkit ``ego_progress_along_expert_route.py``,
``ego_is_making_progress.py``; yaml ``score_progress_threshold: 2``, ``min_progress_threshold: 0.2``)."""

from __future__ import annotations

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EgoStates, EpisodeStates, ExpertRoute
from .common import MetricResult
from .context import _center_route, _containing_sets, _Graph

SCORE_PROGRESS_THRESHOLD_M = 2.0  # [m]
MIN_PROGRESS_RATIO = 0.2


def progress_ratio(ego_progress_m: float, expert_progress_m: float) -> float:
    """devkit: 0 if ego < -2 m, else min(1, max(ego, 2) / max(expert, 2))."""
    thr = SCORE_PROGRESS_THRESHOLD_M
    if ego_progress_m < -thr:
        return 0.0
    return float(min(1.0, max(ego_progress_m, thr) / max(expert_progress_m, thr)))


def expert_route_lane_ids(lane_map: LaneMap, expert: EgoStates) -> tuple[str, ...]:
    """The expert route as the devkit derives it: ``get_route`` over the expert's centre poses, then
    ``get_route_simplified`` (consecutive repeats removed), keeping each element's first lane."""
    dist = lane_map.lane_distances(expert.center_xy, max_distance=6.0)
    graph = _Graph(lane_map)
    route = _center_route(_containing_sets(dist), dist, lane_map.in_intersection(expert.center_xy, lane_dist=dist),
                          graph)
    simplified: list[set[int]] = []
    for objs in route:
        if objs and (not simplified or not (simplified[-1] & objs)):
            simplified.append(objs)
    return tuple(lane_map.lanes[min(objs)].lane_id for objs in simplified)


class _RouteBaselines:
    """The route's roadblocks (consecutive lanes of one roadblock merged) with the baseline of the first lane."""

    def __init__(self, lane_map: LaneMap, lane_ids: tuple[str, ...]):
        self.lane_map = lane_map
        blocks, base = [], []
        for lane_id in lane_ids:
            rb = lane_map.lane(lane_id).roadblock_id
            if not blocks or blocks[-1] != rb:
                blocks.append(rb)
                base.append(lane_map.index_of(lane_id))
        self.base = np.array(base, dtype=np.intp)
        roadblock_of = np.array([lane.roadblock_id for lane in lane_map.lanes], dtype=object)
        self.members = [np.flatnonzero(roadblock_of == rb) for rb in blocks]
        self.length = lane_map.lengths[self.base]
        firsts = np.array([lane_map.lanes[i].centerline[0] for i in self.base])
        lasts = np.array([lane_map.lanes[i].centerline[-1] for i in self.base])
        n = len(self.base)
        # first_on[a, b] / last_on[a, b]: arc length on baseline b of the first / last point of baseline a
        self.first_on = np.stack([lane_map.project(firsts, np.full(n, b))[0] for b in self.base], axis=1)
        self.last_on = np.stack([lane_map.project(lasts, np.full(n, b))[0] for b in self.base], axis=1)

    def lookups(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """([P, R] pose in roadblock r, [P, R] arc length of the pose on baseline r)."""
        dist = self.lane_map.lane_distances(poses, max_distance=1.0)
        inside = np.stack([(dist[:, m] <= 1e-9).any(axis=1) for m in self.members], axis=1)
        s = np.stack([self.lane_map.project(poses, np.full(len(poses), b))[0] for b in self.base], axis=1)
        return inside, s

    def per_frame_progress(self, poses: np.ndarray) -> np.ndarray:
        """devkit ``PerFrameProgressAlongRouteComputer``: [P] progress per pose [m] (0 at the first)."""
        inside, s = self.lookups(poses)
        n_blocks = len(self.base)
        cur, prev = 0, float(s[0, 0])
        out = np.zeros(len(poses))
        for i in range(1, len(poses)):
            if inside[i, cur]:
                out[i], prev = s[i, cur] - prev, float(s[i, cur])
                continue
            # get_multi_block_progress: look for the next route roadblock containing the pose, summing skipped ones
            skipped_progress, skipped, nxt = 0.0, None, cur + 1
            while nxt < n_blocks:
                if inside[i, nxt]:
                    in_prev = self.length[cur] - prev
                    in_new = s[i, nxt] - self.last_on[cur, nxt]
                    out[i] = in_prev + in_new + skipped_progress
                    cur, prev = nxt, float(s[i, nxt])
                    break
                if nxt + 1 >= n_blocks:
                    break
                src = cur if skipped is None else skipped
                skipped = nxt
                nxt += 1
                skipped_progress += self.first_on[nxt, skipped] - self.last_on[src, skipped]
        return out


def ego_progress_along_expert_route(states: EpisodeStates, lane_map: LaneMap,
                                    expert_route: ExpertRoute | None) -> MetricResult:
    """Ratio of the ego's progress along the expert route to the expert's (1 without an expert route).

    per_frame[t] is the ratio with the ego's progress up to frame t against the expert's total progress.
    Details: ``ego_progress_m`` [T] per-frame ego progress, ``ego_total_m``, ``expert_total_m``.
    """
    t_total = states.n_frames
    if expert_route is None or not expert_route.has_route:
        return MetricResult(1.0, np.ones(t_total), {"ego_total_m": float("nan"), "expert_total_m": float("nan")})
    baselines = _RouteBaselines(lane_map, expert_route.lane_ids)
    ego_prog = baselines.per_frame_progress(states.ego.center_xy)
    if expert_route.expert_progress_m is not None:
        expert_total = float(expert_route.expert_progress_m)
    else:
        expert_total = float(baselines.per_frame_progress(expert_route.expert.center_xy).sum())
    cum = np.cumsum(ego_prog)
    per_frame = np.array([progress_ratio(v, expert_total) for v in cum])
    return MetricResult(float(per_frame[-1]), per_frame,
                        {"ego_progress_m": ego_prog, "ego_total_m": float(cum[-1]), "expert_total_m": expert_total})


def ego_is_making_progress(progress: MetricResult) -> MetricResult:
    """1 if the progress ratio is >= 0.2, else 0 (devkit reads ``ego_progress_along_expert_route``'s ratio)."""
    per_frame = (progress.per_frame >= MIN_PROGRESS_RATIO).astype(float)
    return MetricResult(float(progress.score >= MIN_PROGRESS_RATIO), per_frame)
