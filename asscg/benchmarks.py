"""Built-in suites (``BENCHMARKS``) and adapters (``ADAPTERS``). The entries come from light modules; each
suite imports its heavy parts only when it is built."""

from __future__ import annotations

from .adapters.nuplan_like import suite as _nuplan_like
from .core.registry import ADAPTERS, BENCHMARKS

BENCHMARKS.add("nuplan_like", _nuplan_like.NUPLAN_LIKE)
ADAPTERS.add("nuplan_like.fastslow", _nuplan_like.FAST_SLOW)
ADAPTERS.add("nuplan_like.untrained", _nuplan_like.UNTRAINED)


# navsim_like: a SuiteFactory in a light module (torch, OpenCV and the scenes load when the suite is built).
from .adapters.navsim_like.suite import NAVSIM_BRANCHES, NAVSIM_LIKE  # noqa: E402
from .core.registry import ADAPTERS  # noqa: E402

BENCHMARKS.add("navsim_like", NAVSIM_LIKE)
ADAPTERS.add("navsim_like.branches", NAVSIM_BRANCHES)
