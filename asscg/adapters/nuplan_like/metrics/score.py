"""The nuPlan closed-loop score of one episode, its running per-frame values, reward-shaping terms and means.

S = 100 * NAC * DAC * EMP * DDC * (5 EP + 5 TTC + 4 SLC + 2 C) / 16 (devkit ``WeightedAverageMetricAggregator``
with the CLS-R config; multipliers NAC, DAC, EMP, DDC; weighted EP, TTC, SLC, C).

:data:`METRIC_VERSION` names the scoring conventions; a change that moves scores for the same recorded rollout
bumps it, and what caches or stores scores (pool scores, episode files) is keyed by it.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from asscg.core.protocols import ScoreBreakdown, ShapingTerms
from ..world.lanemap import LaneMap
from ..world.states import EgoStates, EpisodeStates, ExpertRoute
from .collisions import Collision, find_collisions, no_ego_at_fault_collisions
from .comfort import ego_is_comfortable
from .context import route_context
from .direction import driving_direction_compliance
from .drivable import drivable_area_compliance
from .progress import ego_is_making_progress, ego_progress_along_expert_route, expert_route_lane_ids
from .speed_limit import speed_limit_compliance
from .ttc import time_to_collision_within_bound

#: nm-1: 151 states scored against the 151-state expert log, centre acceleration a d + v omega n, the jerk
#: filters composed without rounding in between. nm-2 (the devkit's conventions): the history handed to the
#: metrics is the 150 states at planner calls (one fewer than the expert log), the centre acceleration is
#: (a + r (omega^2 + alpha)) along the heading (lateral 0), and the filtered acceleration is rounded to 8 decimals
#: before it is differentiated into jerk.
METRIC_VERSION = "nm-2"

MULTIPLIERS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "ego_is_making_progress",
               "driving_direction_compliance")
WEIGHTS = {"ego_progress_along_expert_route": 5.0, "time_to_collision_within_bound": 5.0,
           "speed_limit_compliance": 4.0, "ego_is_comfortable": 2.0}
W_TOTAL = sum(WEIGHTS.values())  # 16
W_NON_PROGRESS = W_TOTAL - WEIGHTS["ego_progress_along_expert_route"]  # 11
COMPONENT_KEYS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                  "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
                  "speed_limit_compliance", "ego_is_comfortable")
PER_FRAME_KEYS = ("ttc", "lim", "comf", "coll", "drivable", "direct", "prog")


@dataclass(frozen=True)
class EpisodeScore:
    """One episode's nuPlan score.

    Attributes:
        score: 0-100 scene score.
        components: the eight metric scores in [0, 1], keys ``COMPONENT_KEYS``.
        collisions: every first-contact collision, typed (at fault or not).
        per_frame: running values [T] over frames 0..t, keys ``PER_FRAME_KEYS``: ``ttc`` (TTC within bound),
            ``lim`` (speed limit), ``comf`` (comfort), ``coll`` (at-fault collisions), ``drivable``, ``direct``
            (driving direction), ``prog`` (progress ratio). At t = T-1 each equals its component.
        details: per-metric extras (per-frame TTC [s], overspeed [m/s], filtered comfort signals, ...).
    """

    score: float
    components: Mapping[str, float]
    collisions: tuple[Collision, ...] = ()
    per_frame: Mapping[str, np.ndarray] = field(default_factory=dict)
    details: Mapping[str, Any] = field(default_factory=dict)

    def to_breakdown(self) -> ScoreBreakdown:
        """As the core contract's :class:`~asscg.core.protocols.ScoreBreakdown`."""
        return ScoreBreakdown(score=self.score, components=dict(self.components), per_frame=dict(self.per_frame))


def combine(components: Mapping[str, float]) -> float:
    """0-100 score from the eight components (devkit aggregator formula)."""
    mult = float(np.prod([components[k] for k in MULTIPLIERS]))
    weighted = sum(w * components[k] for k, w in WEIGHTS.items()) / W_TOTAL
    return 100.0 * mult * weighted


def score_episode(states: EpisodeStates, lane_map: LaneMap, expert_route: ExpertRoute | None) -> EpisodeScore:
    """Score one recorded episode with the nuPlan closed-loop metrics.

    Args:
        states: the episode's ego and track states.
        lane_map: the scene's map.
        expert_route: the expert's route and progress; ``None`` or an empty route means "no expert route"
            (progress ratio 1, as in the devkit).
    """
    ctx = route_context(states, lane_map)
    collisions = find_collisions(states, lane_map, ctx)
    nac = no_ego_at_fault_collisions(states, lane_map, ctx, collisions)
    dac = drivable_area_compliance(states, lane_map, ctx)
    ddc = driving_direction_compliance(states, lane_map, ctx)
    ep = ego_progress_along_expert_route(states, lane_map, expert_route)
    emp = ego_is_making_progress(ep)
    ttc = time_to_collision_within_bound(states, lane_map, ctx, collisions)
    slc = speed_limit_compliance(states, lane_map, ctx)
    comf = ego_is_comfortable(states)
    results = dict(zip(COMPONENT_KEYS, (nac, dac, ddc, emp, ep, ttc, slc, comf)))
    components = {k: float(v.score) for k, v in results.items()}
    per_frame = {"ttc": ttc.per_frame, "lim": slc.per_frame, "comf": comf.per_frame, "coll": nac.per_frame,
                 "drivable": dac.per_frame, "direct": ddc.per_frame, "prog": ep.per_frame}
    return EpisodeScore(score=combine(components), components=components, collisions=tuple(collisions),
                        per_frame=per_frame, details={k: dict(v.details) for k, v in results.items()})


def score_states(states: EpisodeStates, lane_map: LaneMap, expert: EgoStates | None) -> ScoreBreakdown:
    """The nuplan_like scoring recipe, shared by the benchmark's ``score``, the episode files and their rescoring.

    The conventions of what is handed in are the devkit's (:data:`METRIC_VERSION` nm-2):

    - ``states`` is the episode's *history*, the states the planner was called at (frames 0..149 of a done
      episode, ``NuplanLikeWorld.history_states``), and ``expert`` the expert's full log (frames 0..150,
      ``NuplanLikeWorld.episode_states``), one state longer: the devkit's ``SimulationHistory`` has a sample per
      planner call, N-1 for a scenario of N iterations, while ``scenario.get_expert_ego_trajectory`` has all N.
    - the ego's ``acceleration_xy`` is the centre acceleration of the devkit's kinematic bicycle,
      (a + r (omega^2 + alpha)) (cos h, sin h) [m/s^2] (rear-axle acceleration (a, 0) shifted to the centre;
      lateral 0), as the world records it.

    The expert route is the chain of lanes the ``expert``'s driven states visit (:func:`expert_route_lane_ids`;
    ``None``: no expert route, progress ratio 1); :func:`score_episode` scores ``states`` against it. Returns the
    score clipped to [0, 100], the eight components and the running values ``PER_FRAME_KEYS`` as float64 [T]
    arrays over frames 0..T-1.
    """
    route = ExpertRoute(expert_route_lane_ids(lane_map, expert), expert) if expert is not None else ExpertRoute()
    result = score_episode(states, lane_map, route)
    per_frame = {k: np.asarray(v, dtype=np.float64) for k, v in result.per_frame.items()}
    return ScoreBreakdown(float(np.clip(result.score, 0.0, 100.0)), dict(result.components), per_frame=per_frame)


def shaping_terms(per_frame: Mapping[str, np.ndarray] | Sequence[Mapping[str, float]]) -> ShapingTerms:
    """Potential-based shaping of the paper (Stage II): Phi_t = N_t G_t / 16 with N_t = 5 TTC_t + 4 Lim_t +
    2 Comf_t and G_t = Coll_t Drivable_t Direct_t; terminal = (16 - 11) / 16 * Prog_T * G_T.

    ``potentials[0]`` is the potential before the first frame, fixed at 11/16 (a clean episode: every
    non-progress metric 1, G = 1), so that with gamma = 1 the shaping sum telescopes to Phi_T - 11/16, a
    *constant* shift of the non-progress part of the score; ``potentials[t + 1]`` is the value after frame t.
    Then sum_t (Phi_{t+1} - Phi_t) + terminal = (N_T + 5 Prog_T) G_T / 16 - 11/16 (EMP is not part of it).

    Args:
        per_frame: ``EpisodeScore.per_frame`` (name -> [T]) or a sequence of per-frame mappings with the same
            keys (what a benchmark's ``shaping`` receives).
    """
    if not isinstance(per_frame, Mapping):
        per_frame = {k: np.array([frame[k] for frame in per_frame], dtype=float) for k in PER_FRAME_KEYS}
    missing = [k for k in PER_FRAME_KEYS if k not in per_frame]
    if missing:
        raise KeyError(f"shaping_terms: per_frame lacks {missing}")
    v = {k: np.asarray(per_frame[k], dtype=float) for k in PER_FRAME_KEYS}
    n_t = 5 * v["ttc"] + 4 * v["lim"] + 2 * v["comf"]
    g_t = v["coll"] * v["drivable"] * v["direct"]
    potentials = np.concatenate([[W_NON_PROGRESS / W_TOTAL], n_t * g_t / W_TOTAL])
    terminal = (W_TOTAL - W_NON_PROGRESS) / W_TOTAL * float(v["prog"][-1] * g_t[-1]) if len(g_t) else 0.0
    return ShapingTerms(potentials=potentials, terminal=terminal)


def aggregate(scores: Sequence[float | EpisodeScore | ScoreBreakdown], types: Sequence[str] | None = None) -> dict:
    """Mean over scenes (the devkit's final score: per-type means weighted by scene count = the plain mean) and
    per-type means. Failed episodes must be passed as 0 (they count in the means).

    Returns:
        ``{"mean": float, "n": int, "per_type": {type: mean}, "per_type_n": {type: n}}``.
    """
    values = np.array([s if isinstance(s, (int, float, np.floating)) else s.score for s in scores], dtype=float)
    if types is not None and len(types) != len(values):
        raise ValueError(f"aggregate: {len(types)} types for {len(values)} scores")
    groups: dict[str, list[float]] = defaultdict(list)
    for value, kind in zip(values, types or ()):
        groups[kind].append(float(value))
    return {
        "mean": float(values.mean()) if len(values) else float("nan"),
        "n": int(len(values)),
        "per_type": {k: float(np.mean(v)) for k, v in sorted(groups.items())},
        "per_type_n": {k: len(v) for k, v in sorted(groups.items())},
    }
