"""Result type and small helpers shared by the metric modules."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .context import RouteContext, route_context


@dataclass(frozen=True)
class MetricResult:
    """One metric's outcome for an episode.

    Attributes:
        score: the metric's score in [0, 1] over the whole episode (the devkit's ``metric_score``).
        per_frame: [T] running value: the score the metric would give the episode cut after frame t.
        details: metric-specific extras (e.g. the per-frame TTC [s], the collision list).
    """

    score: float
    per_frame: np.ndarray
    details: Mapping[str, Any] = field(default_factory=dict)


def timestamps_us(states: EpisodeStates) -> np.ndarray:
    """[T] int64 timestamps [us]; the devkit computes horizons and means from integer microseconds."""
    return np.round(states.ego.time_s * 1e6).astype(np.int64)


def ensure_context(states: EpisodeStates, lane_map: LaneMap, ctx: RouteContext | None) -> RouteContext:
    return route_context(states, lane_map) if ctx is None else ctx
