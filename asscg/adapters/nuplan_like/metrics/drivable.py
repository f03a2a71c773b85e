"""drivable_area_compliance (devkit ``drivable_area_compliance.py``; yaml ``max_violation_threshold: 0.3``)."""

from __future__ import annotations

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .common import MetricResult, ensure_context
from .context import RouteContext

MAX_VIOLATION_M = 0.3  # [m]


def drivable_area_compliance(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None = None,
                             max_violation_m: float = MAX_VIOLATION_M) -> MetricResult:
    """1 unless some frame has a corner "far" from the drivable area, else 0.

    devkit: a corner is outside when it has no lane / connector and is not in the drivable-area layer; an outside
    corner is far unless it is < 0.3 m from the ego centre's lane / connector or < 0.3 m from the drivable area.

    Details: ``corners_in_drivable_area`` [T] bool, ``far`` [T] bool per frame.
    """
    ctx = ensure_context(states, lane_map, ctx)
    t_total = states.n_frames
    no_lane = np.array([[not s for s in corners] for corners in ctx.corner_routes], dtype=bool).reshape(t_total, 4)
    outside = no_lane & (ctx.distance_to_drivable > 1e-9)
    near_center_lane = np.zeros((t_total, 4), dtype=bool)
    for t in np.flatnonzero(outside.any(axis=1)):
        lanes = sorted(ctx.center_route[t])
        if lanes:
            near_center_lane[t] = ctx.corner_lane_dist[t][:, lanes].min(axis=1) < max_violation_m
    far = (outside & ~near_center_lane & (ctx.distance_to_drivable >= max_violation_m)).any(axis=1)
    per_frame = 1.0 - np.maximum.accumulate(far).astype(float)
    return MetricResult(float(per_frame[-1]), per_frame, {"corners_in_drivable_area": ~outside.any(axis=1),
                                                          "far": far})
