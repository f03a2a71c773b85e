"""driving_direction_compliance (devkit ``driving_direction_compliance.py``; 2 m / 6 m within 1 s)."""

from __future__ import annotations

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .common import MetricResult, ensure_context, timestamps_us
from .context import RouteContext

COMPLIANCE_M = 2.0  # [m] backwards within the horizon still compliant
VIOLATION_M = 6.0  # [m] backwards within the horizon is a violation
TIME_HORIZON_S = 1.0  # [s]


def direction_score(max_backwards_m: float) -> float:
    """1 if < 2 m, 0.5 if < 6 m, else 0 (devkit thresholds, strict)."""
    if max_backwards_m < COMPLIANCE_M:
        return 1.0
    return 0.5 if max_backwards_m < VIOLATION_M else 0.0


def driving_direction_compliance(states: EpisodeStates, lane_map: LaneMap,
                                 ctx: RouteContext | None = None) -> MetricResult:
    """Worst movement against the lane direction within any 1 s window, scored 1 / 0.5 / 0.

    devkit: per-frame progress is the change of the centre's arc length along the baseline of its current lane
    (the route's first object); it is 0 without a lane, at the first sample and whenever the lane changes (reset).
    The window sum at i covers samples max(0, i - n) .. i with n = int(1 s / mean dt) (11 samples at 10 Hz); the
    score reads |min over i|.

    Details: ``progress`` [T] per-frame progress [m], ``window_progress`` [T] window sums [m].
    """
    ctx = ensure_context(states, lane_map, ctx)
    t_total = states.n_frames
    route = ctx.center_route
    lane = np.array([min(r) if r else -1 for r in route])
    s = np.zeros(t_total)
    has = lane >= 0
    if has.any():
        s[has] = lane_map.project(states.ego.center_xy[has], lane[has])[0]
    progress = np.zeros(t_total)
    prev_id, prev_s = (lane[0] if has[0] else None), None
    for i in range(t_total):
        if not has[i]:
            continue
        if prev_id is not None and lane[i] == prev_id:
            # devkit: ``if prev_distance_to_start is not None and distance_to_start`` -- s == 0 counts as no progress
            progress[i] = s[i] - prev_s if prev_s is not None and s[i] else 0.0
            prev_s = s[i]
        else:
            prev_s, prev_id = None, lane[i]
    ts = timestamps_us(states)
    n = int(TIME_HORIZON_S * 1e6 / np.mean(np.diff(ts))) if t_total > 1 else 0
    csum = np.concatenate([[0.0], np.cumsum(progress)])
    idx = np.arange(t_total)
    window = csum[idx + 1] - csum[np.maximum(0, idx - n)]
    running_min = np.minimum.accumulate(window)
    per_frame = np.array([direction_score(abs(v)) for v in running_min])
    return MetricResult(float(per_frame[-1]), per_frame, {"progress": progress, "window_progress": window})
