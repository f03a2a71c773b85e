"""Frames per second of the nuPlan-like world with the ``idm`` planner on one core, and the share of time
spent in metric computation (``score_episode``). Prints both and writes JSON.

    .venv/bin/python bench/world_speed.py --seeds 1 --out bench/results/world_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=1, help="seeds per scenario type")
    ap.add_argument("--types", default="all")
    ap.add_argument("--out", default="bench/results/world_speed.json")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from asscg.adapters.nuplan_like.metrics import score_episode
    from asscg.adapters.nuplan_like.observation import build_observation
    from asscg.adapters.nuplan_like.planners import make_planner
    from asscg.adapters.nuplan_like.scenarios import SCENARIO_TYPES, generate
    from asscg.adapters.nuplan_like.states import ExpertRoute
    from asscg.adapters.nuplan_like.world import NuplanLikeWorld

    types = SCENARIO_TYPES if args.types == "all" else args.types.split(",")
    rows = []
    for t in types:
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            world = NuplanLikeWorld(generate(t, seed), f"{t}/{seed}")
            t1 = time.perf_counter()
            planner = make_planner("idm")
            planner.reset(None)
            t_plan = 0.0
            while not world.done:
                a = time.perf_counter()
                plan = planner.plan(build_observation(world))
                t_plan += time.perf_counter() - a
                world.step(plan)
            t2 = time.perf_counter()
            score_episode(world.episode_states(), world.lane_map(), ExpertRoute())
            t3 = time.perf_counter()
            rows.append({"type": t, "seed": seed, "agents": len(world.agents), "setup_s": t1 - t0,
                         "loop_s": t2 - t1, "planner_s": t_plan, "metric_s": t3 - t2, "frames": world.n_frames})
            print(f"{t:55s} agents={len(world.agents):3d} fps={world.n_frames / (t2 - t1):6.1f} "
                  f"metric={t3 - t2:.3f}s", flush=True)
    frames = sum(r["frames"] for r in rows)
    loop = sum(r["loop_s"] for r in rows)
    setup = sum(r["setup_s"] for r in rows)
    metric = sum(r["metric_s"] for r in rows)
    planner = sum(r["planner_s"] for r in rows)
    total = loop + setup + metric
    summary = {"frames": frames, "fps_world_and_idm": frames / loop, "fps_including_setup_and_metrics": frames / total,
               "metric_share": metric / total, "planner_share": planner / total, "setup_share": setup / total,
               "mean_agents": float(np.mean([r["agents"] for r in rows]))}
    print(json.dumps(summary, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
