"""Built-in benchmark suites, registered lazily: their heavy modules are imported only when used."""

from __future__ import annotations

from .core.registry import BENCHMARKS


@BENCHMARKS.register("nuplan_like")
def nuplan_like(**options):
    """Closed loop, 10 Hz, 150 frames, the 14 nuPlan scenario types on highway-env (``asscg.adapters.nuplan_like``)."""
    from .adapters.nuplan_like.suite import make_suite

    return make_suite(**options)


# navsim_like: a SuiteFactory in a light module (torch, OpenCV and the scenes load when the suite is built).
from .adapters.navsim_like.suite import NAVSIM_BRANCHES, NAVSIM_LIKE  # noqa: E402
from .core.registry import ADAPTERS  # noqa: E402

BENCHMARKS.add("navsim_like", NAVSIM_LIKE)
ADAPTERS.add("navsim_like.branches", NAVSIM_BRANCHES)
