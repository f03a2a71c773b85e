"""The planner contract of the nuPlan-like world and the adapter that lets the core runner evaluate planners.

A planner is reset once per scene, then called once per frame with the frame's :class:`Observation` (or, when
``privileged`` is True, the :class:`PrivilegedState` oracle view) and returns an 8 s :class:`Trajectory`.
Planners never see simulator objects.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from asscg.core.protocols import BufferedGuidance, GateCues, Guidance, Scenario, SceneTokens

from ..world.trajectory import Trajectory


@runtime_checkable
class Planner(Protocol):
    """A reference planner.

    Attributes:
        name: registry name and result-table row name.
        privileged: True for oracles: ``plan`` receives a ``PrivilegedState`` (all agents, scripted futures,
            light timing) instead of an ``Observation``; such rows are upper bounds, not submissions.
    """

    name: str
    privileged: bool

    def reset(self, scenario: Scenario | None) -> None:
        """Clear per-scene state."""

    def plan(self, obs: Any) -> Trajectory:
        """The trajectory to follow from this frame (rear-axle poses, >= 8 s)."""


class PlannerAdapter:
    """Wrap a :class:`Planner` as a ``ClosedLoopAdapter`` (no slow branch), for the runner's policy ``never``.

    ``encode`` returns one constant token, ``query_slow`` a zero latent (cheap), ``plan_fast`` calls the planner.
    A privileged planner needs ``privileged_source`` (e.g. ``benchmark.privileged_state``), called at each frame.
    """

    token_dim = 4
    guidance_dim = 4
    cue_dim = 0

    def __init__(self, planner: Planner, privileged_source: Callable[[], Any] | None = None):
        if planner.privileged and privileged_source is None:
            raise ValueError(f"planner {planner.name!r} is privileged: pass privileged_source=benchmark.privileged_state")
        self.planner = planner
        self.privileged_source = privileged_source
        self.name = f"planner:{planner.name}"

    def reset(self, scenario: Scenario) -> None:
        self.planner.reset(scenario)

    def encode(self, observation: Any) -> SceneTokens:
        return SceneTokens(np.zeros((1, self.token_dim), np.float32), np.ones(1, bool), source=self.name)

    def cues(self, observation: Any, tokens: SceneTokens, guidance: BufferedGuidance | None) -> GateCues:
        return GateCues(source=self.name)

    def query_slow(self, observation: Any, tokens: SceneTokens) -> Guidance:
        return Guidance(np.zeros(self.guidance_dim, np.float32), intent="", source=self.name)

    def plan_fast(self, observation: Any, tokens: SceneTokens, guidance: BufferedGuidance | None) -> Trajectory:
        if self.planner.privileged:
            return self.planner.plan(self.privileged_source())
        return self.planner.plan(observation)
