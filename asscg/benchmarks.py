"""Built-in suites (``BENCHMARKS``) and adapters (``ADAPTERS``). The entries come from light modules; each
suite imports its heavy parts (highway-env, torch, OpenCV, scenes) only when it is built."""

from __future__ import annotations

from .adapters.navsim_like import suite as _navsim_like
from .adapters.nuplan_like import suite as _nuplan_like
from .core.registry import ADAPTERS, BENCHMARKS

BENCHMARKS.add("nuplan_like", _nuplan_like.NUPLAN_LIKE)
ADAPTERS.add("nuplan_like.fastslow", _nuplan_like.FAST_SLOW)
ADAPTERS.add("nuplan_like.untrained", _nuplan_like.UNTRAINED)
BENCHMARKS.add("navsim_like", _navsim_like.NAVSIM_LIKE)
ADAPTERS.add("navsim_like.branches", _navsim_like.NAVSIM_BRANCHES)
