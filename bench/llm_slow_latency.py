"""Per-call latency of the language-model slow planner (issue 17), in process and through ``asscg serve-slow``,
beside the fast planner's per-frame time and the deliberative planner's per-call time, on the same observations.

Observations: every ``--every``-th frame of the first val scene of each type (``--types``), driven by the
``idm`` reference planner. Per observation, one thread:

* fast: ``encode`` + ``plan_fast`` of the committed fast planner with the null guidance;
* deliberative: ``query_slow`` of the adapter's default slow planner (budget 2);
* language, in process: ``query_slow`` with ``LanguageSlowPlanner`` on the driving LM (local backend);
* language, served: the same through a ``serve-slow`` process on loopback (OpenAI client, one request at a time).

Each timing starts after one untimed warm-up call. Reports mean / median / p90 [ms], the failed calls (by
error type) and the slow/fast ratios of means and of medians::

    python bench/llm_slow_latency.py --out bench/results/nuplan_llm_latency.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter  # noqa: E402
from asscg.adapters.nuplan_like.llm.planner import DRIVING_LM_DIR, LanguageSlowPlanner  # noqa: E402
from asscg.adapters.nuplan_like.planners import make_planner  # noqa: E402
from asscg.adapters.nuplan_like.world.observation import build_observation  # noqa: E402
from asscg.adapters.nuplan_like.world.scenarios import generate  # noqa: E402
from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld  # noqa: E402
from asscg.core.io import atomic_write_json  # noqa: E402
from asscg.llm.backends import LocalChatBackend, OpenAIChatBackend  # noqa: E402
from asscg.llm.config import BackendConfig  # noqa: E402


def _stats(xs: list[float]) -> dict:
    ms = sorted(1000.0 * x for x in xs)
    return {"n": len(ms), "mean_ms": statistics.fmean(ms), "median_ms": statistics.median(ms),
            "p90_ms": ms[min(len(ms) - 1, int(0.9 * len(ms)))]}


def observations(types: list[str], every: int, frames: int) -> list:
    out = []
    for stype in types:
        world = NuplanLikeWorld(generate(stype, 10000), f"{stype}/10000", 10)
        idm = make_planner("idm")
        idm.reset(None)
        for t in range(frames):
            obs = build_observation(world)
            if t % every == 0:
                out.append(obs)
            world.step(idm.plan(obs))
    return out


def _timed(fn, obs_list):
    """Per-observation wall time [s] and error type ("" when it returned), after one untimed warm-up call."""
    try:
        fn(obs_list[0])
    except Exception:
        pass
    times, errors = [], []
    for obs in obs_list:
        t0 = time.perf_counter()
        try:
            fn(obs)
            errors.append("")
        except Exception as exc:  # a failed call is timed too (as the runner does)
            errors.append(type(exc).__name__)
        times.append(time.perf_counter() - t0)
    return times, errors


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--types", default="following_lane_with_lead,waiting_for_pedestrian_to_cross,changing_lane,"
                                        "starting_straight_traffic_light_intersection_traversal")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--model", default=str(DRIVING_LM_DIR))
    ap.add_argument("--port", type=int, default=8765)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    obs_list = observations(args.types.split(","), args.every, args.frames)
    ad = FastSlowAdapter()
    fast, _ = _timed(lambda o: ad.plan_fast(o, ad.encode(o), None), obs_list)
    delib, _ = _timed(lambda o: ad.query_slow(o, ad.encode(o)), obs_list)
    local = FastSlowAdapter(slow=LanguageSlowPlanner(LocalChatBackend(BackendConfig(kind="local",
                                                                                      model_dir=args.model))))
    lang, lang_err = _timed(lambda o: local.query_slow(o, None), obs_list)
    proc = subprocess.Popen([sys.executable, "-m", "asscg.cli", "serve-slow", "--model", args.model, "--port",
                             str(args.port), "--name", "lm"], cwd=ROOT, env={"PYTHONPATH": str(ROOT),
                                                                             "PATH": "/usr/bin:/bin",
                                                                             "HF_HUB_OFFLINE": "1"})
    try:
        cfg = BackendConfig(base_url=f"http://127.0.0.1:{args.port}/v1", model="lm", timeout_s=60.0)
        for _ in range(600):
            try:
                backend = OpenAIChatBackend(cfg)
                break
            except Exception:
                time.sleep(0.2)
        served_ad = FastSlowAdapter(slow=LanguageSlowPlanner(backend))
        served, served_err = _timed(lambda o: served_ad.query_slow(o, None), obs_list)
    finally:
        proc.kill()
        proc.wait()
    f = _stats(fast)
    res = {"command": "python " + " ".join(sys.argv), "threads": 1, "n_observations": len(obs_list),
           "fast_alone": f, "deliberative_budget2": _stats(delib), "language_in_process": _stats(lang),
           "language_served": _stats(served),
           "language_in_process_errors": {e: lang_err.count(e) for e in set(lang_err) if e},
           "language_served_errors": {e: served_err.count(e) for e in set(served_err) if e},
           "slow_fast_ratio_of_means": {"deliberative": _stats(delib)["mean_ms"] / f["mean_ms"],
                                        "language_in_process": _stats(lang)["mean_ms"] / f["mean_ms"],
                                        "language_served": _stats(served)["mean_ms"] / f["mean_ms"]},
           "slow_fast_ratio_of_medians": {"deliberative": _stats(delib)["median_ms"] / f["median_ms"],
                                          "language_in_process": _stats(lang)["median_ms"] / f["median_ms"],
                                          "language_served": _stats(served)["median_ms"] / f["median_ms"]}}
    atomic_write_json(args.out, res)
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
