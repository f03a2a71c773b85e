"""A frozen, simulator-free lane map: what the nuPlan metrics need to know about the road.

A :class:`LaneMap` holds lanes (centreline polylines with a width) and optional extra drivable-area and
intersection polygons. It mirrors the few nuPlan map queries the metrics use:

- which lanes / lane connectors contain a point (the devkit's ``get_current_route_objects``: the one lane that
  contains it, else every lane connector that contains it) -- :meth:`LaneMap.route_objects`;
- the distance from a point to a lane's area and to the drivable area -- :meth:`LaneMap.lane_distances`,
  :meth:`LaneMap.distance_to_drivable`;
- a point's arc length along a lane's baseline (shapely ``linestring.project``) and its lateral offset --
  :meth:`LaneMap.project`;
- whether two lanes are "connected" in the devkit's sense (same lane, or one is an outgoing edge of the other)
  -- :meth:`LaneMap.connected`;
- the speed limit at a lane (a connector takes the max over its incoming and outgoing lanes) --
  :meth:`LaneMap.speed_limit`;
- whether a point lies in an intersection -- :meth:`LaneMap.in_intersection`.

A lane's area is the union of one rectangle per centreline segment (half width = the mean of the segment's
end half widths) and a disc at every interior vertex where the centreline turns (closing the gap on the outside
of a bend), with flat ends. Adjacent lanes of one road share their boundary. Queries are vectorised over points
and lane segments (segment arrays are precomputed at construction); with ``max_distance`` set, far point-segment
pairs are pruned by per-chunk bounding boxes first, which keeps large maps fast. Sample curved centrelines
densely (about every 1-2 m): the area follows the polyline's chords.

Coordinates are world-frame [m]; widths [m]; speed limits [m/s].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np


_CHUNK = 16  # segments per pruning chunk


class LaneMapError(ValueError):
    """A lane or polygon is malformed, or a lane id is unknown."""


@dataclass(frozen=True)
class Lane:
    """One lane or lane connector.

    Attributes:
        lane_id: unique id.
        centerline: [K, 2] baseline points in driving order (K >= 2) [m]; the lane's direction is along it.
        width: lane width [m], a scalar or [K] per point.
        speed_limit: speed limit [m/s], or None when unknown (then no overspeed is counted there).
        successors: ids of the lanes this lane leads into (the devkit's ``outgoing_edges``).
        predecessors: ids of the lanes leading into this one (``incoming_edges``); a link given on one side only
            is mirrored by :class:`LaneMap`.
        is_connector: True for a lane connector (junction lane joining lanes across an intersection).
        in_intersection: True if the lane lies in an intersection (used when no intersection polygon is given).
        left_id: id of the same-direction neighbour on the left, or None.
        right_id: id of the same-direction neighbour on the right, or None.
        roadblock_id: the lane group (nuPlan roadblock) it belongs to; defaults to ``lane_id``. Parallel lanes of
            one road share a roadblock; route progress is measured per roadblock.
    """

    lane_id: str
    centerline: np.ndarray
    width: float | np.ndarray = 3.5
    speed_limit: float | None = None
    successors: tuple[str, ...] = ()
    predecessors: tuple[str, ...] = ()
    is_connector: bool = False
    in_intersection: bool = False
    left_id: str | None = None
    right_id: str | None = None
    roadblock_id: str | None = None

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        set_("lane_id", str(self.lane_id))
        name = f"Lane {self.lane_id!r}"
        pts = np.array(self.centerline, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise LaneMapError(f"{name}: centerline must have shape [K>=2, 2], got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise LaneMapError(f"{name}: centerline contains NaN or inf")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg < 1e-9):
            raise LaneMapError(f"{name}: centerline has repeated consecutive points")
        pts.setflags(write=False)
        set_("centerline", pts)
        width = np.broadcast_to(np.asarray(self.width, dtype=np.float64), (pts.shape[0],)).copy()
        if not np.all(np.isfinite(width)) or np.any(width <= 0):
            raise LaneMapError(f"{name}: width must be finite and > 0")
        width.setflags(write=False)
        set_("width", width)
        if self.speed_limit is not None:
            limit = float(self.speed_limit)
            if not np.isfinite(limit) or limit <= 0:
                raise LaneMapError(f"{name}: speed_limit must be finite and > 0 or None, got {limit}")
            set_("speed_limit", limit)
        set_("successors", tuple(str(s) for s in self.successors))
        set_("predecessors", tuple(str(s) for s in self.predecessors))
        set_("roadblock_id", str(self.roadblock_id) if self.roadblock_id is not None else self.lane_id)

    @property
    def length(self) -> float:
        """Baseline length [m]."""
        return float(np.linalg.norm(np.diff(self.centerline, axis=0), axis=1).sum())


def _polygon(points, name: str) -> np.ndarray:
    pts = np.array(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
        raise LaneMapError(f"{name} must be a finite [K>=3, 2] array, got shape {pts.shape}")
    if np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    pts.setflags(write=False)
    return pts


@dataclass(frozen=True)
class _Edges:
    """Edges of a set of closed polygons, stacked for vectorised point queries."""

    a: np.ndarray  # [E, 2] edge starts
    d: np.ndarray  # [E, 2] edge vectors
    start: np.ndarray  # [n_polygons] index of each polygon's first edge

    @classmethod
    def build(cls, polygons: Sequence[np.ndarray]) -> "_Edges":
        if not polygons:
            return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.intp))
        a = np.concatenate(polygons)
        d = np.concatenate([np.roll(p, -1, axis=0) - p for p in polygons])
        start = np.cumsum([0] + [len(p) for p in polygons[:-1]]).astype(np.intp)
        return cls(a, d, start)

    def distances(self, points: np.ndarray) -> np.ndarray:
        """[P, n_polygons] distance [m] from each point to each polygon (0 inside)."""
        if self.start.size == 0:
            return np.zeros((points.shape[0], 0))
        rel = points[:, None, :] - self.a[None]  # [P, E, 2]
        dd = np.einsum("ij,ij->i", self.d, self.d)
        u = np.clip(np.einsum("pej,ej->pe", rel, self.d) / dd, 0.0, 1.0)
        edge_dist = np.linalg.norm(rel - u[..., None] * self.d[None], axis=-1)
        dist = np.minimum.reduceat(edge_dist, self.start, axis=1)
        # Even-odd rule: count edges crossed by a ray towards +x.
        y0, y1 = self.a[:, 1], self.a[:, 1] + self.d[:, 1]
        py = points[:, 1:2]
        straddle = (y0[None] > py) != (y1[None] > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = self.a[None, :, 0] + (py - y0[None]) / self.d[None, :, 1] * self.d[None, :, 0]
        crossings = straddle & (x_cross > points[:, 0:1])
        inside = np.add.reduceat(crossings.astype(np.intp), self.start, axis=1) % 2 == 1
        return np.where(inside, 0.0, dist)


@dataclass(frozen=True)
class LaneMap:
    """Lanes plus optional drivable-area and intersection polygons; immutable and simulator-free.

    Attributes:
        lanes: the lanes and lane connectors (ids unique; successor/predecessor/neighbour ids must exist).
        drivable_polygons: extra drivable-area polygons ([K, 2] each, e.g. shoulders, a car park) beyond the lanes.
            The drivable area is the union of all lane areas and these polygons.
        intersection_polygons: intersection areas ([K, 2] each). When empty, a point is "in an intersection" if a
            lane with ``in_intersection=True`` contains it.
    """

    lanes: tuple[Lane, ...]
    drivable_polygons: tuple[np.ndarray, ...] = ()
    intersection_polygons: tuple[np.ndarray, ...] = ()
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        lanes = tuple(self.lanes)
        if not lanes:
            raise LaneMapError("LaneMap needs at least one lane")
        for lane in lanes:
            if not isinstance(lane, Lane):
                raise LaneMapError(f"LaneMap.lanes must hold Lane objects, got {type(lane).__name__}")
        ids = [lane.lane_id for lane in lanes]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise LaneMapError(f"LaneMap: duplicate lane ids {dup}")
        index = {lane_id: i for i, lane_id in enumerate(ids)}
        succ: list[set[int]] = [set() for _ in lanes]
        for lane in lanes:
            for other, kind in [(s, "successor") for s in lane.successors] + [(p, "predecessor") for p in
                                                                               lane.predecessors]:
                if other not in index:
                    raise LaneMapError(f"Lane {lane.lane_id!r}: unknown {kind} id {other!r}")
            for s in lane.successors:
                succ[index[lane.lane_id]].add(index[s])
            for p in lane.predecessors:
                succ[index[p]].add(index[lane.lane_id])
            for side in ("left_id", "right_id"):
                other = getattr(lane, side)
                if other is not None and other not in index:
                    raise LaneMapError(f"Lane {lane.lane_id!r}: unknown {side} {other!r}")
        object.__setattr__(self, "lanes", lanes)
        object.__setattr__(self, "drivable_polygons",
                           tuple(_polygon(p, f"LaneMap.drivable_polygons[{i}]")
                                 for i, p in enumerate(self.drivable_polygons)))
        object.__setattr__(self, "intersection_polygons",
                           tuple(_polygon(p, f"LaneMap.intersection_polygons[{i}]")
                                 for i, p in enumerate(self.intersection_polygons)))
        n = len(lanes)
        adj = np.zeros((n, n), dtype=bool)  # adj[i, j]: j is an outgoing edge of i
        for i, s in enumerate(succ):
            adj[i, list(s)] = True
        # Segment arrays, contiguous per lane, so that per-lane minima are one ``reduceat``. A segment also owns
        # the disc at its end vertex when the centreline turns there (it closes the gap on the bend's outside).
        a, d, lane_of, s0, hw, disc = [], [], [], [], [], []
        for i, lane in enumerate(lanes):
            pts, half = lane.centerline, lane.width / 2.0
            seg = np.diff(pts, axis=0)
            seg_len = np.linalg.norm(seg, axis=1)
            a.append(pts[:-1])
            d.append(seg)
            lane_of.append(np.full(len(seg), i))
            s0.append(np.concatenate([[0.0], np.cumsum(seg_len)[:-1]]))
            hw.append((half[:-1] + half[1:]) / 2.0)
            turn = np.abs(seg[:-1, 0] * seg[1:, 1] - seg[:-1, 1] * seg[1:, 0]) > 1e-9 * seg_len[:-1] * seg_len[1:]
            disc.append(np.append(np.where(turn, half[1:-1], np.nan), np.nan))
        cat = np.concatenate
        seg_lane = cat(lane_of)
        seg_a, seg_d, seg_hw, seg_disc = cat(a), cat(d), cat(hw), cat(disc)
        seg_start = np.searchsorted(seg_lane, np.arange(n))
        # Chunks of up to _CHUNK consecutive segments of one lane with their bounding boxes, to prune far pairs.
        chunks = []
        for i in range(n):
            stop = seg_start[i + 1] if i + 1 < n else len(seg_lane)
            for k in range(seg_start[i], stop, _CHUNK):
                idx = np.arange(k, min(k + _CHUNK, stop))
                chunks.append(np.pad(idx, (0, _CHUNK - len(idx)), mode="edge"))
        chunk_seg = np.array(chunks, dtype=np.intp)
        ends = np.concatenate([seg_a[chunk_seg], (seg_a + seg_d)[chunk_seg]], axis=1)  # [C, 2 * _CHUNK, 2]
        pad = np.nanmax(np.stack([seg_hw, np.nan_to_num(seg_disc)], -1), axis=1)[chunk_seg].max(axis=1)
        chunk_box = np.concatenate([ends.min(axis=1) - pad[:, None], ends.max(axis=1) + pad[:, None]], axis=1)
        arrays = dict(
            index=index, adj=adj, seg_a=seg_a, seg_d=seg_d, seg_lane=seg_lane, seg_s0=cat(s0), seg_hw=seg_hw,
            seg_len=np.linalg.norm(seg_d, axis=1), seg_start=seg_start, seg_disc=seg_disc,
            chunk_seg=chunk_seg, chunk_lane=seg_lane[chunk_seg[:, 0]], chunk_box=chunk_box,
            is_connector=np.array([lane.is_connector for lane in lanes]),
            lane_in_intersection=np.array([lane.in_intersection for lane in lanes]),
            lengths=np.array([lane.length for lane in lanes]),
            drivable_edges=_Edges.build(self.drivable_polygons),
            intersection_edges=_Edges.build(self.intersection_polygons),
        )
        self._cache.update(arrays)

    # ------------------------------------------------------------------ construction helpers

    @classmethod
    def straight_road(cls, n_lanes: int = 3, length: float = 200.0, width: float = 3.5,
                      speed_limit: float | None = 15.0, *, x0: float = 0.0, y0: float = 0.0,
                      point_spacing: float | None = None, **kwargs) -> "LaneMap":
        """A straight one-way road along +x: ``n_lanes`` lanes "lane_0" (centre at y = y0) .. "lane_{n-1}",
        lane i centred at y0 + i * width (so higher indices are to the left), one roadblock "road".

        Args:
            n_lanes: number of parallel lanes.
            length: road length [m], from x0 to x0 + length.
            width: lane width [m].
            speed_limit: limit of every lane [m/s] (None: unknown).
            point_spacing: distance between centreline points [m] (None: only the two end points).
            **kwargs: passed to :class:`LaneMap` (``drivable_polygons``, ``intersection_polygons``).
        """
        if n_lanes < 1 or length <= 0:
            raise LaneMapError("straight_road needs n_lanes >= 1 and length > 0")
        n_pts = 2 if point_spacing is None else max(2, int(np.ceil(length / point_spacing)) + 1)
        xs = np.linspace(x0, x0 + length, n_pts)
        lanes = []
        for i in range(n_lanes):
            lanes.append(Lane(
                lane_id=f"lane_{i}", centerline=np.stack([xs, np.full_like(xs, y0 + i * width)], -1), width=width,
                speed_limit=speed_limit, left_id=f"lane_{i + 1}" if i + 1 < n_lanes else None,
                right_id=f"lane_{i - 1}" if i > 0 else None, roadblock_id="road",
            ))
        return cls(tuple(lanes), **kwargs)

    @classmethod
    def from_polylines(cls, polylines: Mapping[str, np.ndarray], *, width: float | Mapping[str, float] = 3.5,
                       speed_limit: float | None | Mapping[str, float | None] = None,
                       successors: Mapping[str, Iterable[str]] | None = None, **kwargs) -> "LaneMap":
        """Lanes from ``{lane_id: [K, 2] centreline}``; per-lane ``width`` / ``speed_limit`` may be mappings.
        ``successors`` maps a lane id to its outgoing lane ids; ``kwargs`` go to :class:`LaneMap`."""
        successors = successors or {}
        pick = lambda v, k: v.get(k) if isinstance(v, Mapping) else v  # noqa: E731
        lanes = tuple(Lane(lane_id=k, centerline=v, width=pick(width, k), speed_limit=pick(speed_limit, k),
                           successors=tuple(successors.get(k, ()))) for k, v in polylines.items())
        return cls(lanes, **kwargs)

    # ------------------------------------------------------------------ lookups

    @property
    def lane_ids(self) -> tuple[str, ...]:
        return tuple(lane.lane_id for lane in self.lanes)

    def index_of(self, lane_id: str) -> int:
        """Position of ``lane_id`` in ``lanes``."""
        try:
            return self._cache["index"][lane_id]
        except KeyError:
            raise LaneMapError(f"unknown lane id {lane_id!r}") from None

    def lane(self, lane_id: str) -> Lane:
        return self.lanes[self.index_of(lane_id)]

    @property
    def successor_matrix(self) -> np.ndarray:
        """[L, L] bool, ``[i, j]`` True if lane j is an outgoing edge of lane i."""
        return self._cache["adj"]

    @property
    def is_connector(self) -> np.ndarray:
        """[L] bool, True for lane connectors."""
        return self._cache["is_connector"]

    @property
    def lengths(self) -> np.ndarray:
        """[L] baseline lengths [m]."""
        return self._cache["lengths"]

    def connected(self, a: str, b: str, *, include_neighbours: bool = False) -> bool:
        """True if lanes ``a`` and ``b`` are the same or one is an outgoing edge of the other.

        This is the devkit's notion behind "corners in common or connected lanes" (``route_extractor``): a
        same-direction neighbour is *not* connected (a box straddling two adjacent lanes is mid lane change);
        ``include_neighbours=True`` also accepts left/right neighbours.
        """
        i, j = self.index_of(a), self.index_of(b)
        if i == j or self.successor_matrix[i, j] or self.successor_matrix[j, i]:
            return True
        if include_neighbours:
            la = self.lanes[i]
            return b in (la.left_id, la.right_id) or a in (self.lanes[j].left_id, self.lanes[j].right_id)
        return False

    def speed_limit(self, lane_id: str) -> float | None:
        """Speed limit [m/s] at a lane. devkit (``speed_limit_violation``): a lane uses its own limit; a lane
        connector the max over its incoming and outgoing lanes, and None if any of them has no limit."""
        return self._cache.setdefault("limits", self._limits())[self.index_of(lane_id)]

    def speed_limits(self) -> np.ndarray:
        """[L] effective speed limit per lane [m/s], NaN where unknown (see :meth:`speed_limit`)."""
        return np.array([np.nan if v is None else v for v in self._cache.setdefault("limits", self._limits())])

    def _limits(self) -> list[float | None]:
        adj = self.successor_matrix
        out: list[float | None] = []
        for i, lane in enumerate(self.lanes):
            if not lane.is_connector:
                out.append(lane.speed_limit)
                continue
            edges = [self.lanes[j].speed_limit for j in np.flatnonzero(adj[i] | adj[:, i])]
            out.append(None if not edges or any(v is None for v in edges) else float(max(edges)))
        return out

    # ------------------------------------------------------------------ vectorised geometry

    def _segment_frame(self, points: np.ndarray, sl: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Along-segment coordinate [P, S] (m from the segment start) and signed lateral offset [P, S] (left +),
        over the segments ``sl``."""
        c = self._cache
        rel = points[:, None, :] - c["seg_a"][sl][None]
        unit = c["seg_d"][sl] / c["seg_len"][sl, None]
        along = rel[..., 0] * unit[:, 0] + rel[..., 1] * unit[:, 1]
        lateral = -rel[..., 0] * unit[:, 1] + rel[..., 1] * unit[:, 0]
        return along, lateral

    def _segment_distances(self, points: np.ndarray, seg: np.ndarray) -> np.ndarray:
        """[P, K] distance [m] from points [P, 2] to the areas of segments ``seg`` [P, K] (rectangle + end disc)."""
        c = self._cache
        rel = points[:, None, :] - c["seg_a"][seg]
        length = c["seg_len"][seg]
        unit = c["seg_d"][seg] / length[..., None]
        along = rel[..., 0] * unit[..., 0] + rel[..., 1] * unit[..., 1]
        lateral = -rel[..., 0] * unit[..., 1] + rel[..., 1] * unit[..., 0]
        dist = np.hypot(np.maximum(np.maximum(-along, along - length), 0.0),
                        np.maximum(np.abs(lateral) - c["seg_hw"][seg], 0.0))
        disc = c["seg_disc"][seg]
        has = ~np.isnan(disc)
        if has.any():
            to_end = np.hypot(along - length, lateral)
            dist = np.where(has, np.minimum(dist, np.maximum(to_end - np.nan_to_num(disc), 0.0)), dist)
        return dist

    def lane_distances(self, points, max_distance: float = np.inf) -> np.ndarray:
        """[P, L] distance [m] from each point to each lane's area (0 inside).

        With a finite ``max_distance`` [m], pairs farther apart than that may be reported as inf (they are pruned
        by bounding boxes first, which makes the query fast on large maps); nearer distances stay exact.
        """
        c = self._cache
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        n_lanes = len(self.lanes)
        if not np.isfinite(max_distance):
            seg = np.broadcast_to(np.arange(len(c["seg_lane"])), (points.shape[0], len(c["seg_lane"])))
            return np.minimum.reduceat(self._segment_distances(points, seg), c["seg_start"], axis=1)
        box = c["chunk_box"]
        near = ((points[:, None, 0] >= box[None, :, 0] - max_distance)
                & (points[:, None, 0] <= box[None, :, 2] + max_distance)
                & (points[:, None, 1] >= box[None, :, 1] - max_distance)
                & (points[:, None, 1] <= box[None, :, 3] + max_distance))
        pp, cc = np.nonzero(near)
        out = np.full((points.shape[0], n_lanes), np.inf)
        if pp.size:
            dq = self._segment_distances(points[pp], c["chunk_seg"][cc]).min(axis=1)
            np.minimum.at(out, (pp, c["chunk_lane"][cc]), dq)
        return out

    def lanes_containing(self, points) -> np.ndarray:
        """[P, L] bool, True where a lane (or connector) contains the point."""
        return self.lane_distances(points, max_distance=1.0) <= 1e-9

    def route_objects(self, points, lane_dist: np.ndarray | None = None) -> np.ndarray:
        """[P, L] bool: the devkit's ``get_current_route_objects`` per point -- the (first) lane containing it,
        else every lane connector containing it, else nothing."""
        inside = self.lanes_containing(points) if lane_dist is None else lane_dist <= 1e-9
        lanes = inside & ~self.is_connector[None]
        first = np.zeros_like(lanes)
        has_lane = lanes.any(axis=1)
        first[np.flatnonzero(has_lane), lanes[has_lane].argmax(axis=1)] = True
        return np.where(has_lane[:, None], first, inside & self.is_connector[None])

    def project(self, points, lane_idx) -> tuple[np.ndarray, np.ndarray]:
        """Arc length s [m] of the closest baseline point to each point (shapely ``project``) and the signed
        lateral offset [m] (left of the baseline positive), on lane ``lane_idx`` (int index or id, per point or
        shared).

        Returns:
            ([P], [P]) s in [0, lane length], lateral offset.
        """
        c = self._cache
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if isinstance(lane_idx, str):
            lane_idx = self.index_of(lane_idx)
        lane_idx = np.broadcast_to(np.asarray(lane_idx, dtype=np.intp), (points.shape[0],))
        s_out, lat_out = np.zeros(points.shape[0]), np.zeros(points.shape[0])
        bounds = np.append(c["seg_start"], len(c["seg_lane"]))
        for lane in np.unique(lane_idx):
            rows = np.flatnonzero(lane_idx == lane)
            sl = slice(bounds[lane], bounds[lane + 1])
            along, lateral = self._segment_frame(points[rows], sl)
            t = np.clip(along, 0.0, c["seg_len"][sl][None])
            best = np.hypot(along - t, lateral).argmin(axis=1)
            pick = np.arange(len(rows))
            s_out[rows] = c["seg_s0"][sl][best] + t[pick, best]
            lat_out[rows] = lateral[pick, best]
        return s_out, lat_out

    def distance_to_drivable(self, points, lane_dist: np.ndarray | None = None) -> np.ndarray:
        """[P] distance [m] from each point to the drivable area (lanes and drivable polygons; 0 inside)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if lane_dist is None:
            lane_dist = self.lane_distances(points)
        dist = lane_dist.min(axis=1)
        poly = self._cache["drivable_edges"].distances(points)
        return np.minimum(dist, poly.min(axis=1)) if poly.shape[1] else dist

    def distance_to_drivable_polygons(self, points) -> np.ndarray:
        """[P] distance [m] to the nearest extra drivable polygon (inf when there is none)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        poly = self._cache["drivable_edges"].distances(points)
        return poly.min(axis=1) if poly.shape[1] else np.full(points.shape[0], np.inf)

    def in_intersection(self, points, lane_dist: np.ndarray | None = None) -> np.ndarray:
        """[P] bool: inside an intersection polygon (or, without polygons, inside an ``in_intersection`` lane)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.intersection_polygons:
            return (self._cache["intersection_edges"].distances(points) <= 0.0).any(axis=1)
        flags = self._cache["lane_in_intersection"]
        if not flags.any():
            return np.zeros(points.shape[0], dtype=bool)
        if lane_dist is None:
            lane_dist = self.lane_distances(points)
        return ((lane_dist <= 1e-9) & flags[None]).any(axis=1)
