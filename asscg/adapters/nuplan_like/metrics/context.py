"""Map lookups shared by several metrics, computed once per episode (the devkit's ``ego_lane_change`` products).

The devkit computes, in ``EgoLaneChangeStatistics``, the lanes of the ego centre at each frame
(``ego_driven_route`` via ``get_route``), the lanes of each box corner (``extract_corners_route``) and the frames
at which all four corners lie in common or connected lanes (``timestamps_in_common_or_connected_route_objs``);
drivable area, driving direction, speed limit, at-fault collisions and TTC all read them. This module
reproduces those three products, with the same candidate-tracking rules, over a :class:`LaneMap`.

Route objects are sets of lane indices into ``LaneMap.lanes``; the devkit's "first object" of a list is the
lowest index here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates

_NEAR_M = 6.0  # [m] lane distances beyond this may be inf (the largest threshold read is the devkit's 5 m)


@dataclass(frozen=True)
class RouteContext:
    """Per-episode map lookups.

    Attributes:
        corners: [T, 4, 2] ego corners FL, RL, RR, FR [m].
        corner_lane_dist: [T, 4, L] distance of each corner to each lane's area [m] (inf beyond 6 m).
        center_lane_dist: [T, L] distance of the ego centre to each lane's area [m] (inf beyond 6 m).
        center_route: T sets of lane indices: the lanes / connectors of the ego centre (devkit ``get_route``).
        corner_routes: T tuples of 4 sets: the lanes / connectors of each corner (``extract_corners_route``).
        in_common_or_connected: [T] bool, all corners in common or connected lanes (a lane change or leaving the
            lanes makes it False).
        rear_axle_in_intersection: [T] bool.
        distance_to_drivable: [T, 4] corner distance to the drivable area [m] (0 inside; inf beyond 6 m of any
            lane unless a drivable polygon is nearer).
    """

    corners: np.ndarray
    corner_lane_dist: np.ndarray
    center_lane_dist: np.ndarray
    center_route: tuple[frozenset, ...]
    corner_routes: tuple[tuple[frozenset, frozenset, frozenset, frozenset], ...]
    in_common_or_connected: np.ndarray
    rear_axle_in_intersection: np.ndarray
    distance_to_drivable: np.ndarray


def _containing_sets(dist: np.ndarray) -> list[set[int]]:
    rows, cols = np.nonzero(dist <= 1e-9)
    bounds = np.searchsorted(rows, np.arange(dist.shape[0] + 1))
    return [set(cols[bounds[i]:bounds[i + 1]].tolist()) for i in range(dist.shape[0])]


class _Graph:
    """Successor / predecessor sets and connector flags of a lane map, for set-based route logic."""

    def __init__(self, lane_map: LaneMap):
        adj = lane_map.successor_matrix
        self.succ = [set(np.flatnonzero(row).tolist()) for row in adj]
        self.pred = [set(np.flatnonzero(col).tolist()) for col in adj.T]
        self.connector = lane_map.is_connector.tolist()

    def current_route_objects(self, inside: set[int]) -> set[int]:
        """devkit ``get_current_route_objects``: the one lane containing the point, else all its connectors."""
        lanes = [i for i in inside if not self.connector[i]]
        return {min(lanes)} if lanes else {i for i in inside if self.connector[i]}

    def with_candidates(self, inside: set[int], candidates: set[int]) -> set[int]:
        """devkit ``get_route_obj_with_candidates``: candidates containing the point, else (single candidate)
        its outgoing edges containing the point."""
        found = candidates & inside
        if not found and len(candidates) == 1:
            found = self.succ[next(iter(candidates))] & inside
        return found

    def out_closure(self, objs: set[int]) -> set[int]:
        return objs.union(*(self.succ[i] for i in objs)) if objs else set()

    def in_closure(self, objs: set[int]) -> set[int]:
        return objs.union(*(self.pred[i] for i in objs)) if objs else set()


def _remove_extra_lane_connectors(route: list[set[int]], graph: _Graph) -> list[set[int]]:
    """devkit ``remove_extra_lane_connectors``: cut multi-connector frames down to the connector ego ends in."""
    rev = route[::-1]
    for ind, cur in enumerate(list(rev)):
        if ind == 0 or len(cur) <= 1:
            continue
        nxt = rev[ind - 1]
        if len(cur) > len(nxt) and all(o in cur for o in nxt):
            rev[ind] = nxt
        nxt = rev[ind - 1]
        if nxt and not graph.connector[min(nxt)]:
            keep = {o for o in cur if o in graph.pred[min(nxt)]}
            if keep:
                rev[ind] = keep
    return rev[::-1]


def _center_route(inside: list[set[int]], lane_dist: np.ndarray, in_intersection: np.ndarray,
                  graph: _Graph) -> list[set[int]]:
    """devkit ``get_route`` over the ego centre poses."""
    route: list[set[int]] = []
    cur: set[int] = set()
    for ind, here in enumerate(inside):
        if cur:
            cur = graph.with_candidates(here, cur)
        if not cur:
            cur = graph.current_route_objects(here)
            # devkit: a pose that slips out of the previous lane connector into another one (or off the lanes in
            # an intersection) stays on the previous connector if it is within 5 m of it.
            if ind > 1 and route[-1] and graph.connector[min(route[-1])] and (
                (cur and graph.connector[min(cur)]) or (not cur and in_intersection[ind])
            ):
                near = {o for o in route[-1] if lane_dist[ind, o] < 5.0}
                if near:
                    cur = near
        route.append(cur)
    return _remove_extra_lane_connectors(route, graph)


def _corner_routes(inside: list[list[set[int]]], graph: _Graph) -> list[tuple[set[int], ...]]:
    """devkit ``extract_corners_route``: per-corner lanes, using the previous frame's corner lanes as candidates."""
    out = []
    cand: set[int] = set()
    for ind, corners in enumerate(inside):
        per_corner, nxt = [], set()
        for here in corners:
            found = graph.with_candidates(here, cand) if cand else set()
            if not found:
                found = graph.current_route_objects(here)
                if ind == 1:  # devkit quirk: only at the second frame do re-searched lanes join the candidates
                    cand = cand | found
            nxt |= found
            per_corner.append(found)
        out.append(tuple(per_corner))
        cand = nxt
    return out


def _common_or_connected(corners: tuple[set[int], ...], graph: _Graph) -> set[int] | None:
    """devkit ``extract_common_or_connecting_route_objs``: set() if all corners are off the lanes, None if some
    are or the corners span unconnected lanes, else the common / connecting lanes."""
    empty = [not c for c in corners]
    if all(empty):
        return set()
    if any(empty):
        return None
    common = set.intersection(*map(set, corners))
    if common:
        return common
    fl, rl, rr, fr = corners
    rr_out, rl_out = graph.out_closure(rr), graph.out_closure(rl)
    if (rl & rr_out) | (rr & rl_out):
        both = (graph.in_closure(fl) & rr_out) & (graph.in_closure(fr) & rl_out)
        if both:
            return both
    return None


def route_context(states: EpisodeStates, lane_map: LaneMap) -> RouteContext:
    """Compute the shared map lookups of one episode (one vectorised distance query for 5 T points)."""
    ego = states.ego
    t = ego.n_frames
    corners = ego.corners()
    pts = np.concatenate([corners.reshape(-1, 2), ego.center_xy, ego.rear_axle_xy])
    dist = lane_map.lane_distances(pts, max_distance=_NEAR_M)
    corner_dist = dist[: 4 * t].reshape(t, 4, -1)
    center_dist = dist[4 * t: 5 * t]
    rear_dist = dist[5 * t:]
    graph = _Graph(lane_map)
    center_inside = _containing_sets(center_dist)
    center_in_inter = lane_map.in_intersection(ego.center_xy, lane_dist=center_dist)
    center = _center_route(center_inside, center_dist, center_in_inter, graph)
    flat = _containing_sets(corner_dist.reshape(4 * t, -1))
    corner = _corner_routes([flat[4 * i: 4 * i + 4] for i in range(t)], graph)
    common = np.array([bool(_common_or_connected(c, graph)) for c in corner], dtype=bool)
    drivable = lane_map.distance_to_drivable(pts[: 4 * t], lane_dist=dist[: 4 * t]).reshape(t, 4)
    return RouteContext(
        corners=corners,
        corner_lane_dist=corner_dist,
        center_lane_dist=center_dist,
        center_route=tuple(frozenset(c) for c in center),
        corner_routes=tuple(tuple(frozenset(s) for s in c) for c in corner),
        in_common_or_connected=common,
        rear_axle_in_intersection=lane_map.in_intersection(ego.rear_axle_xy, lane_dist=rear_dist),
        distance_to_drivable=drivable,
    )
