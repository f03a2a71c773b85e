"""The ``navsim_like`` suite on the one pipeline: a one-shot benchmark presented as one-frame episodes.

* benchmark: ``OneShotEpisodes(NavsimLikeBenchmark(store))``; space: ``BINARY_SPACE`` (FAST = the null action,
  SLOW = the costly one); the gate trains on navval (scenes the branches never saw), evaluates on navtest (and
  navhard through ``eval.also_splits``).
* adapter: ``OneShotEpisodeAdapter(NavsimAdapter(models_dir, consistency))``: the fast branch always runs (it
  feeds the gate), the slow branch only on SLOW. Registered also as the adapter ``navsim_like.branches``.
* reference planners: ``pdm_closed`` (privileged), ``constant_velocity``, ``expert_log`` (privileged: the logged
  expert poses), each run alone with the ``never`` row.
* prepare: generate the splits' scenes and navhard if missing, train both branches (resumable) into
  ``branches_dir`` (default ``OUT/branches``); returns the adapter options ``{"models_dir", "consistency"}``.

This module is light (no torch, no OpenCV at import): the registry and the CLI import it; ``build_suite`` imports
the heavy parts.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from asscg.core.actions import BINARY_SPACE
from asscg.core.protocols import Suite, SuiteKind, SuiteSplits
from asscg.core.suite import AdapterEntry, SuiteFactory

from .options import BRANCHES, SEED0, NavsimLikeOptions

log = logging.getLogger("asscg")

NAVHARD = "navhard"


def split_specs(o: NavsimLikeOptions) -> list:
    """The generated splits of the options (``store.SplitSpec``), in generation order."""
    from .store import SplitSpec

    if o.types is not None:
        types = tuple(o.types)
    else:
        from asscg.adapters.nuplan_like.world import SCENARIO_TYPES

        types = tuple(SCENARIO_TYPES)
    return [SplitSpec("navtest", SEED0["navtest"], o.test_seeds, tuple(o.t0_frames), types),
            SplitSpec("navtrain", SEED0["navtrain"], o.train_seeds, tuple(o.t0_frames), types),
            SplitSpec("navval", SEED0["navval"], o.val_seeds, tuple(o.val_t0_frames), types)]


def store_of(o: NavsimLikeOptions):
    from .store import SceneStore

    return SceneStore(o.scene_root)


def branches_dir(o: NavsimLikeOptions, out_dir: str | Path) -> Path:
    return Path(o.branches_dir) if o.branches_dir else Path(out_dir) / "branches"


def generate_scenes(o: NavsimLikeOptions, store, splits: tuple[str, ...] | None = None) -> None:
    """Generate (or complete) the options' splits (default: all three) in ``store``; skips what is there."""
    for spec in split_specs(o):
        if splits is None or spec.name in splits:
            store.generate(spec, workers=o.workers)


def ensure_navhard(o: NavsimLikeOptions, bench) -> None:
    """navhard = the ``navhard_fraction`` of navtest on which PDM-Closed scores lowest (a subset manifest); written
    when missing or when it no longer fits navtest (other scenes, another fraction)."""
    store = bench.store
    test_ids = store.scene_ids("navtest")
    k = max(1, int(round(o.navhard_fraction * len(test_ids))))
    if store.manifest_path(NAVHARD).is_file():
        man = store.manifest(NAVHARD)
        if man.get("subset_of") == "navtest" and man.get("k") == k and set(man["scene_ids"]) <= set(test_ids):
            return
    scores = {}
    for sc in bench.scenes("navtest"):
        scene = bench.load(sc)
        scores[sc.scene_id] = bench.score(scene, bench.reference(scene)[1]).score
    hard = sorted(scores, key=lambda s: (scores[s], s))[:k]
    store.write_subset(NAVHARD, "navtest", hard, {"selection": "lowest PDM-Closed PDMS", "k": k})


def train_branches(o: NavsimLikeOptions, store, out: Path, which: tuple[str, ...] = BRANCHES, *,
                   epochs: dict[str, int] | None = None, head: str | None = None) -> dict[str, Path]:
    """Train (or resume) the branches ``which`` on navtrain into ``out``; finished ones are kept (navtrain is not
    even loaded). A finished branch with another head is refused (one line naming it)."""
    from asscg.core.checkpoint import read_checkpoint_meta

    from .train_branch import train_branch

    head = head or o.head
    epochs = {"fast": o.fast_epochs, "slow": o.slow_epochs, **(epochs or {})}
    stems, todo = {}, []
    for name in which:
        stem = out / name
        if stem.with_suffix(".json").exists():
            meta = read_checkpoint_meta(stem)
            kind = meta.get("branch_kind", "vit")
            if name == "slow" and kind != o.slow_kind:
                raise ValueError(f"navsim_like: {stem} is a {kind!r} slow branch, the options ask for slow_kind "
                                 f"{o.slow_kind!r}; use another benchmark.options.branches_dir")
            if kind == "vit" and meta.get("head", "mlp") != head:
                raise ValueError(f"navsim_like: {stem} is a {meta.get('head', 'mlp')!r}-head {name} branch, the "
                                 f"options ask for head {head!r}; use another benchmark.options.branches_dir")
            if meta.get("epochs_done", 0) >= epochs[name]:
                stems[name] = stem
                continue
        todo.append(name)
    if todo:
        generate_scenes(o, store, ("navtrain",))
        train = list(store.load("navtrain").values())
        for name in todo:
            if name == "slow" and o.slow_kind == "perceive_plan":
                from .perception import train_perception

                stems[name] = train_perception(train, out, epochs=epochs[name], batch_size=o.batch_size)
                continue
            stems[name] = train_branch(name, train, out, epochs=epochs[name], head=head, batch_size=o.batch_size)
    return stems


def prepare(o: NavsimLikeOptions, bench, out_dir: str | Path) -> dict[str, Any]:
    """The suite's prepare stage: scenes, navhard, both branches; returns the adapter options."""
    generate_scenes(o, bench.store)
    ensure_navhard(o, bench)
    out = branches_dir(o, out_dir)
    train_branches(o, bench.store, out)
    return {"models_dir": str(out), "consistency": bool(o.consistency_cue)}


def branches_adapter(benchmark: Any = None, models_dir: str | None = None, consistency: bool = False):
    """The fast-slow adapter over trained branches (``models_dir`` holds ``fast`` and ``slow``)."""
    if not models_dir:
        raise ValueError("navsim_like: the adapter needs benchmark.adapter_options.models_dir, a folder with the "
                         "trained fast and slow branches (a run's prepare stage trains them and sets it)")
    from asscg.core.oneshot import OneShotEpisodeAdapter

    from .adapter import NavsimAdapter

    return OneShotEpisodeAdapter(NavsimAdapter(models_dir, consistency=consistency))


def build_suite(o: NavsimLikeOptions) -> Suite:
    from asscg.core.oneshot import OneShotEpisodeAdapter, OneShotEpisodes

    from .adapter import NavsimLikeBenchmark, PlannerBranch
    from .planners import constant_velocity, pdm_closed

    bench = NavsimLikeBenchmark(store_of(o))

    def planner(name: str, plan, privileged: bool):
        return lambda: (OneShotEpisodeAdapter(PlannerBranch(name, plan)), privileged)

    return Suite(
        name="navsim_like", kind=SuiteKind.ONE_SHOT, space=BINARY_SPACE, benchmark=OneShotEpisodes(bench),
        make_adapter=lambda models_dir=None, consistency=o.consistency_cue: branches_adapter(
            None, models_dir, consistency),
        # PDM-Closed plans from scratch here (its row's latency is its own compute; the benchmark keeps its own
        # cached copy as the EP reference).
        planners={"pdm_closed": planner("pdm_closed", pdm_closed, True),
                  "constant_velocity": planner("constant_velocity", constant_velocity, False),
                  "expert_log": planner("expert_log", lambda scene: scene.expert_poses, True)},
        prepare=lambda out_dir: prepare(o, bench, out_dir),
        splits=SuiteSplits(train="navval", val="navval", test="navtest"),
    )


def _commands():
    from .cli import app

    return app


def _test_options() -> dict[str, Any]:
    """A tiny instance (one scenario type, one snapshot per split, one epoch per branch) in its own store under
    the cache root, so it never touches a real store; generated once (about 20 s), then reused."""
    from asscg.adapters.nuplan_like.paths import cache_root

    return {"types": ["changing_lane"], "t0_frames": [10], "val_t0_frames": [10], "train_seeds": 1,
            "val_seeds": 1, "test_seeds": 1, "fast_epochs": 1, "slow_epochs": 1, "batch_size": 4, "workers": 1,
            "scene_root": str(cache_root() / "navsim_like" / "tiny_scenes")}


NAVSIM_LIKE = SuiteFactory(
    "navsim_like", NavsimLikeOptions, build_suite, commands=_commands,
    summary="one shot, NAVSIM v1.1 PDMS on snapshots of nuplan_like expert rollouts (asscg.adapters.navsim_like)",
    test_options=_test_options())
#: ``ADAPTERS`` entry ``navsim_like.branches``: the suite's own adapter, by name.
NAVSIM_BRANCHES = AdapterEntry("navsim_like", branches_adapter, "the trained fast and slow camera branches")
