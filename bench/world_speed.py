"""Speed of the nuplan_like closed-loop world with the ``idm`` planner on one core (GitHub issue 3).

``--seeds`` scenes per scenario type (default one: the first ``val`` seed, 10000; ``--seed`` to change), run in this process
with one torch thread. Per scene it times separately:

- ``setup_s``: ``benchmark.reset`` (scene generation, lane sampling, the 2 s warm-up under the warm-up controller);
- ``loop_s``: the 150 decision frames, run through the core's frame step (``EpisodeStepper``, the planner as a
  ``PlannerAdapter`` under ``never``), the sum of their parts: planner (``planner_s``: observation -> trajectory)
  + world step (tracker, highway-env traffic, collision and red-light checks, recording) + building the next
  frozen observation;
- ``metric_s``: ``benchmark.score()`` (all nuPlan metrics and their running per-frame values, pure functions over
  the recorded states).

The expert rollout each scene needs as its progress reference is computed (or read from the cache) *before*
timing: it is a one-off per scene, cached on disk. Reported:

- ``fps_world_and_idm`` = frames / sum(loop_s): frames per second of world + idm;
- ``fps_including_setup_and_metrics`` = frames / sum(setup_s + loop_s + metric_s);
- ``metric_share`` = sum(metric_s) / sum(setup_s + loop_s + metric_s): share of an episode's time spent in
  metric computation; ``planner_share`` and ``setup_share`` likewise.

    .venv/bin/python bench/world_speed.py --out bench/results/world_speed.json [--repeat 2] [--seed 10000] [--seeds 1]

Run it on an otherwise idle core; on a shared machine the fps are a lower bound (the shares are less affected).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark  # noqa: E402
from asscg.adapters.nuplan_like.planners import PlannerAdapter, make_planner  # noqa: E402
from asscg.adapters.nuplan_like.world.scenarios import GENERATOR_VERSION, SCENARIO_TYPES  # noqa: E402
from asscg.core.policies import make_policy  # noqa: E402
from asscg.core.protocols import Scenario  # noqa: E402
from asscg.core.stepper import EpisodeStepper, run_stepper  # noqa: E402


def run_scene(bench: NuplanLikeBenchmark, stype: str, seed: int, planner: str = "idm") -> dict:
    """One episode of ``planner`` through the core's frame step (``PlannerAdapter``, row ``never``), timed."""
    sc = Scenario(f"{stype}/{seed}", stype, seed, "bench")
    bench.expert_record(sc)  # the progress reference: computed or cached before timing
    adapter = PlannerAdapter(make_planner(planner), bench.privileged_state)
    t0 = time.perf_counter()
    stepper = EpisodeStepper(bench, adapter, sc, policy_name="never").start()
    t1 = time.perf_counter()
    ep = run_stepper(stepper, make_policy("never"))  # the frames, then the benchmark's score
    # the frames' parts (planner, world step + next observation, the wrapper's constant tokens); the score timed
    # again on its own, a pure function of the recorded states
    loop_s = sum(f.encode_s + f.gate_s + f.fast_s + f.step_s for f in ep.frames)
    t2 = time.perf_counter()
    bench.score(ep)
    metric_s = time.perf_counter() - t2
    return {"type": stype, "seed": seed, "agents": len(bench.world.agents), "setup_s": t1 - t0, "loop_s": loop_s,
            "planner_s": sum(f.fast_s for f in ep.frames), "metric_s": metric_s, "frames": len(ep.frames),
            "score": float(ep.score)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results/world_speed.json")
    ap.add_argument("--seed", type=int, default=10_000, help="first seed (10000: val, whose experts are cached)")
    ap.add_argument("--seeds", type=int, default=1, help="seeds per scenario type")
    ap.add_argument("--types", default="all", help="comma-separated scenario types")
    ap.add_argument("--repeat", type=int, default=1, help="runs per scene; the fastest is kept")
    ap.add_argument("--planner", default="idm")
    args = ap.parse_args(argv)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    bench = NuplanLikeBenchmark()
    rows = []
    types = SCENARIO_TYPES if args.types == "all" else tuple(args.types.split(","))
    for stype, seed in [(t, args.seed + i) for t in types for i in range(args.seeds)]:
        runs = [run_scene(bench, stype, seed, args.planner) for _ in range(max(1, args.repeat))]
        best = min(runs, key=lambda r: r["setup_s"] + r["loop_s"] + r["metric_s"])
        rows.append(best)
        print(f"{stype:56s} agents {best['agents']:3d}  setup {best['setup_s']:.2f} s  loop {best['loop_s']:.2f} s "
              f"(planner {best['planner_s']:.2f})  metrics {best['metric_s']:.2f} s  -> "
              f"{best['frames'] / best['loop_s']:.1f} fps", flush=True)
    tot = {k: sum(r[k] for r in rows) for k in ("setup_s", "loop_s", "planner_s", "metric_s", "frames", "agents")}
    episode_s = tot["setup_s"] + tot["loop_s"] + tot["metric_s"]
    summary = {"planner": args.planner, "generator_version": GENERATOR_VERSION, "frames": tot["frames"],
               "fps_world_and_idm": tot["frames"] / tot["loop_s"],
               "fps_including_setup_and_metrics": tot["frames"] / episode_s,
               "metric_share": tot["metric_s"] / episode_s, "planner_share": tot["planner_s"] / episode_s,
               "setup_share": tot["setup_s"] / episode_s, "mean_agents": tot["agents"] / len(rows),
               "load_average_1min": os.getloadavg()[0], "cpu_count": os.cpu_count(), "python": platform.python_version()}
    print(json.dumps(summary, indent=1))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1) + "\n")
    return summary


if __name__ == "__main__":
    main()
