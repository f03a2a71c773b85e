"""The ``nuplan_like`` registry entry: the closed-loop benchmark, its reference planners and gate defaults."""

from __future__ import annotations

from typing import Any

from .benchmark import NuplanLikeBenchmark, NuplanLikeConfig
from .planners import PLANNERS, PlannerAdapter, make_planner


class NuplanLikeSuite:
    """Benchmark + reference planners (``asscg eval --benchmark nuplan_like --planner expert,idm``).

    The AsyncDriver-style fast-slow adapter (``adapter``,
    :class:`~asscg.adapters.nuplan_like.fastslow.adapter.FastSlowAdapter`) is the GameFormer-style fast planner
    with the deliberative slow planner; ``benchmark.adapter=<spec>`` swaps in another one.
    """

    kind = "closed_loop"
    name = "nuplan_like"

    def __init__(self, **options: Any):
        self.benchmark = NuplanLikeBenchmark(NuplanLikeConfig(**options))
        self._adapter = None
        self.extra_policies: dict[str, Any] = {}
        self.policy_params: dict[str, dict[str, Any]] = {}
        self.runtime_defaults: dict[str, Any] = {}
        self.planners = sorted(PLANNERS)

    @property
    def adapter(self):
        if self._adapter is None:
            # The default fast-slow adapter (built on first use: it loads the fast planner's weights).
            from .fastslow.adapter import FastSlowAdapter

            self._adapter = FastSlowAdapter(self.benchmark)
        return self._adapter

    @adapter.setter
    def adapter(self, value) -> None:
        self._adapter = value

    def planner_adapter(self, name: str):
        """(adapter, privileged) for a reference planner run alone."""
        planner = make_planner(name)
        return PlannerAdapter(planner, privileged_source=self.benchmark.privileged_state), bool(planner.privileged)


def make_suite(**options: Any) -> NuplanLikeSuite:
    return NuplanLikeSuite(**options)
