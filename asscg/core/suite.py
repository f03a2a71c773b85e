"""A *suite* bundles what an evaluation needs: a benchmark, its default adapter, and benchmark-specific policies.

A suite is what the ``BENCHMARKS`` registry holds: a factory ``factory(**options) -> suite`` whose result has

* ``name``: the benchmark name; ``kind``: ``"closed_loop"`` or ``"one_shot"``;
* ``benchmark``: a ``ClosedLoopBenchmark`` (or ``OneShotBenchmark``);
* ``adapter``: the default fast-slow adapter (users may pass their own through ``ADAPTERS``);
* ``extra_policies``: row name -> zero-argument factory of benchmark-specific policies (e.g. an oracle);
* ``policy_params``: row name -> default constructor parameters for the built-in policies (e.g. thresholds of
  the difficulty trigger, calibrated to the adapter's signal scale);
* ``runtime_defaults``: keyword defaults for ``RuntimeConfig`` (e.g. ``max_reuse_age``);
* optionally ``planner_adapter(name) -> (adapter, privileged)``: a reference planner (no slow branch) wrapped as
  an adapter, evaluated with the policy ``never`` (``asscg eval --planner NAME``).

Suites are rebuilt inside worker processes from ``(name, options)``, so options must be plain data.
"""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Any, Mapping

from .registry import ADAPTERS, BENCHMARKS


@lru_cache(maxsize=8)
def _cached_suite(name: str, options_json: str, adapter: str | None) -> Any:
    options = json.loads(options_json)
    suite = BENCHMARKS.get(name)(**options)
    if adapter and adapter.startswith("planner:"):
        if not hasattr(suite, "planner_adapter"):
            raise KeyError(f"benchmark {name!r} has no reference planners")
        suite.adapter, suite.planner_privileged = suite.planner_adapter(adapter.split(":", 1)[1])
    elif adapter:
        suite.adapter = ADAPTERS.get(adapter)(suite.benchmark, **options.get("adapter_options", {}))
    return suite


def make_suite(name: str, options: Mapping[str, Any] | None = None, adapter: str | None = None) -> Any:
    """Build (once per process) the suite registered as ``name``.

    ``adapter`` swaps in a registered adapter, or ``"planner:NAME"`` a reference planner of the suite.
    """
    return _cached_suite(name, json.dumps(dict(options or {}), sort_keys=True), adapter)
