"""The closed-loop simulated world (highway-env based): scenes and their traffic, the ego and its tracker, the
recorded states, the simulator-free lane map, observations, and the route / IDM geometry.

The names in ``__all__`` are the world's public surface for code outside ``nuplan_like`` (``navsim_like`` uses
only these). They resolve on first use, so that importing a light module of the world (``world.states``,
``world.lanemap``: what the metrics read) does not load highway-env.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

_SURFACE = {  # name -> module of this package
    "GENERATOR_VERSION": "scenarios", "SCENARIO_TYPES": "scenarios", "generate": "scenarios",
    "NuplanLikeWorld": "world", "N_FRAMES": "world", "REJECT_RADIUS_M": "world",
    "Observation": "observation", "PrivilegedState": "observation", "build_observation": "observation",
    "build_privileged": "observation", "Trajectory": "trajectory", "Lane": "lanemap", "LaneMap": "lanemap",
    "IDMConfig": "geometry", "idm_rollout_arrays": "geometry", "route_path": "geometry",
}
__all__ = sorted(_SURFACE)


def __getattr__(name: str) -> Any:
    if name not in _SURFACE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f".{_SURFACE[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
