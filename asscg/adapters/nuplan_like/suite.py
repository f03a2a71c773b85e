"""The ``nuplan_like`` registry entry: the closed-loop benchmark, its fast-slow adapter and reference planners.

``NUPLAN_LIKE`` (a :class:`~asscg.core.suite.SuiteFactory`) takes :class:`~.options.NuplanLikeConfig` as
``benchmark.options`` and builds the suite on first use; the heavy modules (highway-env, torch) are imported
only then. Its own adapter is :class:`~asscg.adapters.nuplan_like.fastslow.adapter.FastSlowAdapter` (the
GameFormer-style fast planner with the deliberative slow planner; ``benchmark.adapter_options`` reach it);
``benchmark.adapter=<spec>`` swaps in another one. Reference planners (``eval.planners`` / ``--planner``):
``expert`` (privileged), ``idm``, ``constant_velocity``.
"""

from __future__ import annotations

from typing import Any, Mapping

from asscg.core.actions import QCD_SPACE
from asscg.core.protocols import Capability, Suite, SuiteKind, SuiteSplits
from asscg.core.suite import AdapterEntry, SuiteFactory

from .options import NuplanLikeConfig
from .paths import DRIVING_LM_DIR, DRIVING_LM_NAME


def build_suite(options: NuplanLikeConfig) -> Suite:
    from .benchmark import NuplanLikeBenchmark
    from .planners import PLANNERS, PlannerAdapter, make_planner

    bench = NuplanLikeBenchmark(options)

    def planner(name: str):
        def make() -> tuple[Any, bool]:
            p = make_planner(name)
            return PlannerAdapter(p, privileged_source=bench.privileged_state), bool(p.privileged)
        return make

    return Suite(
        name="nuplan_like", kind=SuiteKind.CLOSED_LOOP, space=QCD_SPACE, benchmark=bench,
        make_adapter=lambda **adapter_options: _fast_slow(bench, **adapter_options),
        planners={name: planner(name) for name in sorted(PLANNERS)},
        capabilities=frozenset({Capability.PRIVILEGED_STATE, Capability.FORK, Capability.SAVE_EPISODE}),
        splits=SuiteSplits(train="train", val="val", test="hard20"),
        assets=adapter_assets,
    )


def adapter_assets(adapter_options: Mapping[str, Any]) -> dict[str, str]:
    """What a run folder records of the files and versions behind its episodes: the scene generator's and the
    metric conventions' versions, the sha256 of the fast planner's weights (the committed ones unless ``weights``
    names others) and, for a language slow planner with a local checkpoint, of its ``.safetensors`` files."""
    from pathlib import Path

    from asscg.core.checkpoint import read_checkpoint_meta
    from asscg.core.io import sha256_file

    from .fastslow.adapter import DEFAULT_WEIGHTS
    from .metrics.score import METRIC_VERSION
    from .world.scenarios import GENERATOR_VERSION

    # the scenes' generator and the metric conventions too: an episode of either's other version is another one
    out: dict[str, str] = {"generator_version": GENERATOR_VERSION, "metric_version": METRIC_VERSION}
    weights = adapter_options.get("weights", DEFAULT_WEIGHTS)
    if weights is not None:
        out["fast_planner_sha256"] = read_checkpoint_meta(weights)["safetensors_sha256"]
    slow = adapter_options.get("slow_planner")
    if slow:
        from .llm.planner import SlowPlannerSpec

        spec = SlowPlannerSpec.from_dict(dict(slow))
        if spec.kind != "deliberative" and spec.backend_config().kind == "local":
            for f in sorted(Path(spec.backend_config().model_dir).glob("*.safetensors")):
                out[f"slow_planner/{f.name}_sha256"] = sha256_file(f)
    return out


def _fast_slow(benchmark: Any = None, **options: Any):
    from .fastslow.adapter import FastSlowAdapter

    return FastSlowAdapter(benchmark, **options)


def _untrained(benchmark: Any = None, **options: Any):
    from .fastslow.adapter import make_untrained_adapter

    return make_untrained_adapter(benchmark, **options)


def _commands():
    from .cli import app

    return app


NUPLAN_LIKE = SuiteFactory(
    "nuplan_like", NuplanLikeConfig, build_suite, commands=_commands,
    summary="closed loop, 10 Hz, 150 frames, the 14 nuPlan scenario types on highway-env, nuPlan closed-loop score",
    test_options={"max_per_type": 1},
    slow_model=DRIVING_LM_DIR, slow_model_name=DRIVING_LM_NAME,
)
FAST_SLOW = AdapterEntry("nuplan_like", _fast_slow, "AsyncDriver-style: learned fast planner + deliberative slow planner")
UNTRAINED = AdapterEntry("nuplan_like", _untrained,
                         "the fast-slow planner with random weights and a budget-0 slow planner (tests, smoke runs)")
