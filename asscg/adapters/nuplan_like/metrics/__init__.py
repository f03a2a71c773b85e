"""The nuPlan closed-loop metrics as pure functions over recorded states, a lane map and the expert route.

Entry point: :func:`score_episode` (``EpisodeStates``, ``LaneMap``, ``ExpertRoute``) -> :class:`EpisodeScore`;
:func:`score_states` (``EpisodeStates``, ``LaneMap``, the expert's ``EgoStates``) -> ``ScoreBreakdown`` is the
recipe every nuplan_like scoring path uses.
Each metric is also callable on its own and returns a :class:`MetricResult` (score, running per-frame value,
details). Thresholds follow nuplan-devkit's CLS-R configuration; see each module's docstring.
"""

from .collisions import Collision, find_collisions, no_ego_at_fault_collisions
from .comfort import ego_is_comfortable, filtered_comfort_signals
from .common import MetricResult
from .context import RouteContext, route_context
from .direction import driving_direction_compliance
from .drivable import drivable_area_compliance
from .geometry import boxes_overlap, segment_intersects_box
from .progress import ego_is_making_progress, ego_progress_along_expert_route, expert_route_lane_ids, progress_ratio
from .score import (COMPONENT_KEYS, METRIC_VERSION, PER_FRAME_KEYS, EpisodeScore, aggregate, combine, score_episode,
                    score_states, shaping_terms)
from .speed_limit import speed_limit_compliance
from .ttc import time_to_collision, time_to_collision_within_bound

__all__ = [
    "COMPONENT_KEYS", "METRIC_VERSION", "PER_FRAME_KEYS", "Collision", "EpisodeScore", "MetricResult",
    "RouteContext", "aggregate",
    "boxes_overlap", "combine", "drivable_area_compliance", "driving_direction_compliance", "ego_is_comfortable",
    "ego_is_making_progress", "ego_progress_along_expert_route", "expert_route_lane_ids", "filtered_comfort_signals",
    "find_collisions", "no_ego_at_fault_collisions", "progress_ratio", "route_context", "score_episode", "score_states",
    "segment_intersects_box", "shaping_terms", "speed_limit_compliance", "time_to_collision",
    "time_to_collision_within_bound",
]
