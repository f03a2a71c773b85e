"""Reference planners of the nuPlan-like world: ``expert`` (privileged PDM-Closed style), ``idm`` (the world's
lane-following driver, ``world/idm.py``), ``constant_velocity``; :data:`PLANNERS` maps names to classes."""

from __future__ import annotations

from ..world.idm import IDMPlanner
from .base import Planner, PlannerAdapter
from .constant_velocity import ConstantVelocityPlanner
from .expert import ExpertPlanner

PLANNERS: dict[str, type] = {
    "expert": ExpertPlanner,
    "idm": IDMPlanner,
    "constant_velocity": ConstantVelocityPlanner,
}


def make_planner(name: str, **kwargs) -> Planner:
    """Instantiate a registered planner; unknown names list the valid ones."""
    if name not in PLANNERS:
        raise KeyError(f"unknown nuplan_like planner {name!r}; valid: {sorted(PLANNERS)}")
    return PLANNERS[name](**kwargs)


__all__ = ["PLANNERS", "Planner", "PlannerAdapter", "make_planner", "ExpertPlanner", "IDMPlanner",
           "ConstantVelocityPlanner"]
