"""speed_limit_compliance (devkit ``speed_limit_compliance.py``; yaml ``max_overspeed_value_threshold: 2.23``)."""

from __future__ import annotations

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .common import MetricResult, ensure_context, timestamps_us
from .context import RouteContext

MAX_OVERSPEED_VALUE_THRESHOLD = 2.23  # [m/s]


def frame_speed_limits(lane_map: LaneMap, ctx: RouteContext) -> np.ndarray:
    """[T] speed limit at the ego centre [m/s], NaN where none applies.

    devkit ``_get_speed_limit_violation``: on a lane its limit; on lane connectors the max over all their
    incoming and outgoing lanes (NaN if any of those has none); no lane: no limit.
    """
    eff = lane_map.speed_limits()  # connectors already carry max(in, out)
    out = np.full(len(ctx.center_route), np.nan)
    for t, objs in enumerate(ctx.center_route):
        if objs:
            vals = eff[sorted(objs)]
            out[t] = np.nan if np.isnan(vals).any() else vals.max()
    return out


def speed_limit_compliance(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None = None) -> MetricResult:
    """1 without overspeed, else max(0, 1 - sum(overspeed) * dt / (2.23 * duration)).

    dt is the mean step and duration = last - first timestamp [s]; overspeed is ego speed minus the limit where
    positive. per_frame[t] is the same formula over frames 0..t (1 at t = 0, where the duration is 0).
    Details: ``overspeed`` [T] [m/s], ``speed_limit`` [T] [m/s] (NaN: none).
    """
    ctx = ensure_context(states, lane_map, ctx)
    limits = frame_speed_limits(lane_map, ctx)
    over = np.where(np.isnan(limits), 0.0, np.maximum(states.ego.speed - np.nan_to_num(limits, nan=np.inf), 0.0))
    ts = timestamps_us(states).astype(float)
    t_idx = np.arange(len(ts))
    duration = (ts - ts[0]) * 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(t_idx > 0, duration / np.maximum(t_idx, 1), 0.0)  # mean step of frames 0..t
        loss = np.cumsum(over) * dt / (MAX_OVERSPEED_VALUE_THRESHOLD * duration)
    per_frame = np.where((duration > 0) & (np.cumsum(over) > 0), np.maximum(0.0, 1.0 - loss), 1.0)
    return MetricResult(float(per_frame[-1]), per_frame, {"overspeed": over, "speed_limit": limits})
