"""The scenario suite: the 14 nuPlan challenge types, each a seeded generator.

``generate(scenario_type, seed, attempt=0)`` builds a :class:`SceneSetup` deterministically from
``SeedSequence([type index, seed, attempt])``. ``attempt`` > 0 is used when a scene is rejected because
background vehicles collided near the ego (see ``asscg.adapters.nuplan_like.benchmark``); the accepted attempt
and the rejection counts are stored with the scene's expert rollout, and :func:`suite_statistics` reports them.

Bump :data:`GENERATOR_VERSION` whenever a generator's output changes for a given seed: manifests and cached
expert rollouts carry it and refuse to load under another version.
"""

from __future__ import annotations

import numpy as np

from ._common import SceneSetup
from .highway import GENERATORS as _HIGHWAY
from .curves import GENERATORS as _CURVES
from .intersections import GENERATORS as _INTERSECTIONS
from .urban import GENERATORS as _URBAN

GENERATOR_VERSION = "nl-3"

SCENARIO_TYPES: tuple[str, ...] = (
    "behind_long_vehicle",
    "changing_lane",
    "following_lane_with_lead",
    "high_lateral_acceleration",
    "high_magnitude_speed",
    "low_magnitude_speed",
    "near_multiple_vehicles",
    "starting_left_turn",
    "starting_right_turn",
    "starting_straight_traffic_light_intersection_traversal",
    "stationary_in_traffic",
    "stopping_with_lead",
    "traversing_pickup_dropoff",
    "waiting_for_pedestrian_to_cross",
)

GENERATORS = {**_HIGHWAY, **_CURVES, **_INTERSECTIONS, **_URBAN}
assert set(GENERATORS) == set(SCENARIO_TYPES), sorted(set(SCENARIO_TYPES) ^ set(GENERATORS))

_STATS: dict[str, dict[str, int]] = {}


class UnknownScenarioType(KeyError):
    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def check_type(scenario_type: str, where: str = "") -> str:
    if scenario_type not in GENERATORS:
        prefix = f"{where}: " if where else ""
        raise UnknownScenarioType(f"{prefix}unknown scenario type {scenario_type!r}; valid types: "
                                  f"{', '.join(SCENARIO_TYPES)}")
    return scenario_type


def scene_seed(scenario_type: str, seed: int, attempt: int = 0) -> int:
    """The integer seed a generator actually uses for (type, seed, attempt)."""
    idx = SCENARIO_TYPES.index(check_type(scenario_type))
    return int(np.random.SeedSequence([idx, int(seed), int(attempt)]).generate_state(1)[0])


def generate(scenario_type: str, seed: int, attempt: int = 0) -> SceneSetup:
    """Build one scene of ``scenario_type``; same (type, seed, attempt) -> identical scene."""
    check_type(scenario_type)
    s = scene_seed(scenario_type, seed, attempt)
    setup = GENERATORS[scenario_type](np.random.default_rng(s), s)
    setup.params = {**setup.params, "seed": int(seed), "attempt": int(attempt)}
    return setup


def record_acceptance(scenario_type: str, rejected: int) -> None:
    """Count one accepted scene and the attempts rejected before it (called by the benchmark)."""
    st = _STATS.setdefault(scenario_type, {"scenes": 0, "rejected": 0})
    st["scenes"] += 1
    st["rejected"] += int(rejected)


def suite_statistics() -> dict[str, dict[str, int]]:
    """Per type: scenes accepted in this process and background-collision rejections before them."""
    return {t: dict(_STATS.get(t, {"scenes": 0, "rejected": 0})) for t in SCENARIO_TYPES}


__all__ = ["GENERATOR_VERSION", "SCENARIO_TYPES", "GENERATORS", "SceneSetup", "generate", "scene_seed",
           "check_type", "suite_statistics", "record_acceptance", "UnknownScenarioType"]
