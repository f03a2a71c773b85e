"""Built-in suites (``BENCHMARKS``) and adapters (``ADAPTERS``). The entries come from light modules; each
suite imports its heavy parts only when it is built."""

from __future__ import annotations

from .adapters.nuplan_like import suite as _nuplan_like
from .core.registry import ADAPTERS, BENCHMARKS

BENCHMARKS.add("nuplan_like", _nuplan_like.NUPLAN_LIKE)
ADAPTERS.add("nuplan_like.fastslow", _nuplan_like.FAST_SLOW)
ADAPTERS.add("nuplan_like.untrained", _nuplan_like.UNTRAINED)


@BENCHMARKS.register("navsim_like")
def navsim_like(**options):
    """One shot, NAVSIM v1.1 PDMS on snapshots of nuplan_like expert rollouts (``asscg.adapters.navsim_like``)."""
    from .adapters.navsim_like.suite import make_suite

    return make_suite(**options)
