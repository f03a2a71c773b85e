"""Building the scene manifests (``configs/nuplan_like/manifests/{train,val,hard20}.json``; format and loading in
:mod:`asscg.adapters.nuplan_like.manifests`).

Seeds: train 0.., val 10000.., hard20 pool 20000... Build (from the repository root)::

    .venv/bin/python -m asscg.adapters.nuplan_like.tools.splits train --per-type 60
    .venv/bin/python -m asscg.adapters.nuplan_like.tools.splits val --per-type 20
    .venv/bin/python -m asscg.adapters.nuplan_like.tools.splits hard20 --pool 60 --keep 20 --workers 1 [--time-budget S]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Sequence

from asscg.core.policies import NeverQuery
from asscg.core.protocols import Scenario
from asscg.core.runner import run_episode

from ..benchmark import NuplanLikeBenchmark
from ..manifests import DEFAULT_MANIFEST_DIR, SPLIT_SEED_BASE, seeds_split, write_manifest
from ..metrics import METRIC_VERSION
from ..paths import cache_root
from ..planners import PlannerAdapter, make_planner
from ..world.scenarios import GENERATOR_VERSION, SCENARIO_TYPES


def build_split(split: str, per_type: int, out_dir: str | os.PathLike | None = None) -> Path:
    """``train`` / ``val``: the first ``per_type`` seeds of each type from the split's seed base."""
    scenes = seeds_split(per_type, SPLIT_SEED_BASE[split], split=split)
    return write_manifest(Path(out_dir or DEFAULT_MANIFEST_DIR) / f"{split}.json", split, scenes,
                          per_type=per_type)


def evaluate_scene(scenario_type: str, seed: int, planner: str = "idm", cache_dir: str | None = None) -> dict:
    """Run one planner on one scene (computing/caching the expert rollout) and return its score row."""
    bench = NuplanLikeBenchmark(cache_dir=cache_dir)
    sc = Scenario(f"{scenario_type}/{seed}", scenario_type, int(seed), "pool")
    adapter = PlannerAdapter(make_planner(planner), bench.privileged_state)
    ep = run_episode(bench, adapter, NeverQuery(), sc)  # the core loop, as `asscg eval --planner` runs it
    if ep.failed:
        raise RuntimeError(f"scene {sc.scene_id}: {ep.result.reason}")
    result = ep.result
    rec = bench.expert_record(sc)
    return {"scenario_type": scenario_type, "seed": int(seed), "score": float(result.score),
            "components": dict(result.components), "rejected": rec.rejected}


def _evaluate_star(args):
    return evaluate_scene(*args)


def pool_scores_path(planner: str = "idm", cache_dir: str | None = None) -> Path:
    """JSON-lines file of pool scores, one ``{"scenario_type", "seed", "score", "rejected"}`` per line, next to the
    expert cache and keyed like it by :data:`GENERATOR_VERSION`, and by the metrics' :data:`METRIC_VERSION`
    (scores of other conventions are not reused; delete the file after changing the ``planner``). Scores of
    ``nm-1`` were kept in ``pool_scores/<GENERATOR_VERSION>/<planner>.jsonl``."""
    base = Path(cache_dir).parent if cache_dir else cache_root() / "nuplan_like"
    return base / "pool_scores" / GENERATOR_VERSION / METRIC_VERSION / f"{planner}.jsonl"


def _load_pool_scores(path: Path) -> dict[tuple[str, int], dict]:
    rows: dict[tuple[str, int], dict] = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a killed writer
            if isinstance(r, dict) and {"scenario_type", "seed", "score", "rejected"} <= set(r):
                rows[(r["scenario_type"], int(r["seed"]))] = r
    return rows


def build_hard20(pool_per_type: int = 60, keep: int = 20, planner: str = "idm", workers: int = 1,
                 out_dir: str | os.PathLike | None = None, cache_dir: str | None = None,
                 types: Sequence[str] = SCENARIO_TYPES, progress: bool = True,
                 time_budget_s: float | None = None) -> Path | None:
    """Per type, the ``keep`` lowest-``planner``-score scenes of the seeded pool ``20000 .. 20000+pool-1``
    (ties broken by seed), written to ``hard20.json`` with ``pool_per_type`` recorded.

    Incremental: each pool scene's score is appended to :func:`pool_scores_path` (keyed by generator version
    and planner) as soon as it is known, and scenes already scored are not rerun; scenes
    are evaluated seed-major (seed 20000 of every type, then 20001, ...), so a build stopped early (or by
    ``time_budget_s``, after which no new scene is started) leaves a balanced pool that a later call with the
    same or a smaller ``--pool`` completes. Returns the manifest path, or None when stopped before the pool was
    complete. ``workers`` > 1 runs scenes in that many processes.
    """
    if keep > pool_per_type:
        raise ValueError(f"keep ({keep}) must not exceed pool_per_type ({pool_per_type})")
    base = SPLIT_SEED_BASE["hard20"]
    cache_file = pool_scores_path(planner, cache_dir)
    cache_file.parent.mkdir(parents=True, exist_ok=True)
    done = _load_pool_scores(cache_file)
    wanted = [(t, base + i) for i in range(pool_per_type) for t in types]
    jobs = [(t, s, planner, cache_dir) for t, s in wanted if (t, s) not in done]
    t0 = time.time()
    if progress:
        print(f"hard20 pool: {len(wanted)} scenes, {len(wanted) - len(jobs)} already scored ({cache_file})",
              flush=True)

    def _record(row: dict, k: int) -> None:
        done[(row["scenario_type"], row["seed"])] = row
        with open(cache_file, "a") as fh:
            fh.write(json.dumps({k2: row[k2] for k2 in ("scenario_type", "seed", "score", "rejected")})
                     + "\n")
        if progress and (k + 1) % 10 == 0:
            print(f"hard20 pool: {k + 1}/{len(jobs)} new scenes, {time.time() - t0:.0f} s", flush=True)

    stopped = False
    if workers <= 1:
        for k, job in enumerate(jobs):
            if time_budget_s is not None and time.time() - t0 > time_budget_s:
                stopped = True
                break
            _record(evaluate_scene(*job), k)
    else:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            for k, row in enumerate(ex.map(_evaluate_star, jobs, chunksize=1)):
                _record(row, k)
    if stopped:
        n_full = next((i for i in range(pool_per_type) if any((t, base + i) not in done for t in types)),
                      pool_per_type)
        print(f"hard20 pool: stopped by the time budget; complete pool per type = {n_full}", flush=True)
        return None
    rows = [done[k] for k in wanted]
    chosen = []
    for t in types:
        mine = sorted((r for r in rows if r["scenario_type"] == t), key=lambda r: (r["score"], r["seed"]))[:keep]
        chosen += [Scenario(f"{t}/{r['seed']}", t, r["seed"], "hard20") for r in sorted(mine, key=lambda r: r["seed"])]
    scores = {f"{r['scenario_type']}/{r['seed']}": round(r["score"], 3) for r in rows}
    rejected = {t: sum(int(r["rejected"]) for r in rows if r["scenario_type"] == t) for t in types}
    return write_manifest(Path(out_dir or DEFAULT_MANIFEST_DIR) / "hard20.json", "hard20", chosen,
                          pool_per_type=pool_per_type, keep_per_type=keep, selected_by=planner,
                          selected_by_metric_version=METRIC_VERSION, pool_seed_base=base,
                          pool_rejections_per_type=rejected, pool_scores=scores)


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m asscg.adapters.nuplan_like.tools.splits")
    ap.add_argument("split", choices=["train", "val", "hard20"])
    ap.add_argument("--per-type", type=int, default=60)
    ap.add_argument("--pool", type=int, default=60)
    ap.add_argument("--keep", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out-dir", default=None)
    ap.add_argument("--time-budget", type=float, default=None,
                    help="hard20: start no new pool scene after this many seconds (scores so far are kept)")
    args = ap.parse_args(argv)
    if args.split == "hard20":
        print(build_hard20(args.pool, args.keep, workers=args.workers, out_dir=args.out_dir,
                           time_budget_s=args.time_budget))
    else:
        print(build_split(args.split, args.per_type, args.out_dir))


if __name__ == "__main__":
    main()
