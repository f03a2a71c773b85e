"""Per-frame latency of the nuplan_like fast-slow planner (GitHub issue 4): fast alone, slow alone, always-Query.

* fast alone: ``encode`` + ``plan_fast`` with the null guidance (Never-Query), per frame;
* slow alone: ``query_slow`` (the deliberative planner at budget B), per call;
* always-Query end to end: the core stepper's ``frame_s`` under the ``always`` policy, sync slow calls
  (encode + cues + blocking slow call + fast plan; not the simulator, and not the gate's time, where the
  isolated timings run -- ``always`` itself decides in microseconds).

All on one thread (``torch.set_num_threads(1)``), over the frames of real episodes (the first N scenes of each
listed type, driven by the fast planner under ``always`` through the core's frame step); the isolated timings are
taken on each frame's observation where the gate decides. Budgets are a real knob: ``--budgets 0,1,2,3``.

    python bench/nuplan_planner_latency.py --out bench/results/nuplan_planner_latency.json [--scenes 3] [--weights STEM]

The default budget is the one the weights were trained with (``train_config.slow_budget`` in their JSON), and so
is the mode selection (``--mode-selection``); with ``safe`` the fast planner is also timed choosing its most
probable mode (``learned``) on the same frames, and the ratio of the two is printed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark  # noqa: E402
from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter  # noqa: E402
from asscg.adapters.nuplan_like.fastslow.mode_selection import SELECTIONS  # noqa: E402
from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner, SlowPlannerTimer  # noqa: E402
from asscg.core.io import atomic_write_json  # noqa: E402
from asscg.core.policies import make_policy  # noqa: E402
from asscg.core.protocols import Scenario  # noqa: E402
from asscg.core.stepper import EpisodeStepper, run_stepper  # noqa: E402


def _ms(xs):
    return {"mean_ms": 1e3 * statistics.fmean(xs), "median_ms": 1e3 * statistics.median(xs),
            "p90_ms": 1e3 * sorted(xs)[int(0.9 * (len(xs) - 1))], "n": len(xs)}


class _Timed:
    """The ``always`` row, timing on each frame's observation (before the frame's own slow call and fast plan)
    the fast planner alone (encode + unguided plan) and, every ``every`` frames, the slow planner per budget."""

    learned = False
    privileged = False

    def __init__(self, stepper, timers, every, fast, slow, baseline=None, fast_baseline=None):
        self.base = make_policy("always")
        self.name = self.base.name
        self.stepper, self.timers, self.every, self.fast, self.slow = stepper, timers, every, fast, slow
        self.baseline, self.fast_baseline = baseline, fast_baseline

    def reset(self, context):
        self.base.reset(context)

    def act(self, inp):
        obs, adapter = self.stepper.obs, self.stepper.adapter
        t0 = time.perf_counter()
        adapter.plan_fast(obs, adapter.encode(obs), None)
        self.fast.append(time.perf_counter() - t0)
        if self.baseline is not None:
            t0 = time.perf_counter()
            self.baseline.plan_fast(obs, self.baseline.encode(obs), None)
            self.fast_baseline.append(time.perf_counter() - t0)
        if inp.frame % self.every == 0:
            for b, timer in self.timers.items():
                t0 = time.perf_counter()
                timer(obs)
                self.slow[b].append(time.perf_counter() - t0)
        return self.base.act(inp)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench/results/nuplan_planner_latency.json")
    ap.add_argument("--types", default="behind_long_vehicle,changing_lane,starting_left_turn,"
                                       "waiting_for_pedestrian_to_cross,near_multiple_vehicles")
    ap.add_argument("--seed-base", type=int, default=10_000, help="scene seeds (10000.. = the val split's)")
    ap.add_argument("--scenes", type=int, default=1, help="scenes per type")
    ap.add_argument("--budgets", default="0,1,2,3")
    ap.add_argument("--every", type=int, default=3, help="time the slow planner on every N-th frame")
    ap.add_argument("--weights", default=None, help="fast-planner checkpoint stem (default: the committed weights)")
    ap.add_argument("--mode-selection", default=None, choices=SELECTIONS,
                    help="how the fast planner picks its mode (default: what the weights were trained with)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    bench = NuplanLikeBenchmark()
    options = {"mode_selection": args.mode_selection, **({} if args.weights is None else {"weights": args.weights})}
    adapter = FastSlowAdapter(bench, **options)
    baseline = None
    if adapter.mode_selection != "learned":  # the same network picking its most probable mode, same frames
        baseline = FastSlowAdapter(bench, model=adapter.model, slow=adapter.slow, mode_selection="learned")
    default_budget = adapter.slow.budget
    budgets = [int(b) for b in args.budgets.split(",")]
    timers = {b: SlowPlannerTimer(DeliberativePlanner(budget=b)) for b in budgets}
    fast, fast_baseline, slow = [], [], {b: [] for b in budgets}
    e2e, e2e_fast, e2e_slow = [], [], []
    for t in args.types.split(","):
        for i in range(args.scenes):
            sc = Scenario(f"{t}/{args.seed_base + i}", t, args.seed_base + i)
            stepper = EpisodeStepper(bench, adapter, sc, policy_name="always").start()
            ep = run_stepper(stepper, _Timed(stepper, timers, args.every, fast, slow, baseline, fast_baseline))
            # the always row's own frame time excludes the isolated timings (they run inside the gate's time)
            e2e += [f.frame_s - f.gate_s for f in ep.frames]
            e2e_fast += [f.encode_s + f.fast_s for f in ep.frames]
            e2e_slow += [f.slow_s for f in ep.frames]
            print(f"{sc.scene_id}: {len(ep.frames)} frames, score(always) {ep.score:.1f}", flush=True)
    res = {"fast_alone": _ms(fast), "slow_alone": {str(b): _ms(v) for b, v in slow.items()},
           "always_query_end_to_end": _ms(e2e), "always_query_fast_part": _ms(e2e_fast),
           "always_query_slow_part": _ms(e2e_slow), "default_budget": default_budget,
           "weights": args.weights or "committed", "mode_selection": adapter.mode_selection,
           "threads": torch.get_num_threads()}
    if baseline is not None:
        res["fast_alone_learned_selection"] = _ms(fast_baseline)
        res["selection_cost_ratio"] = res["fast_alone"]["mean_ms"] / res["fast_alone_learned_selection"]["mean_ms"]
    res["slow_fast_ratio"] = {b: res["slow_alone"][b]["mean_ms"] / res["fast_alone"]["mean_ms"] for b in res["slow_alone"]}
    print(f"fast alone       {res['fast_alone']['mean_ms']:.2f} ms/frame (median {res['fast_alone']['median_ms']:.2f}, "
          f"{adapter.mode_selection} mode selection)")
    if baseline is not None:
        print(f"  learned selection {res['fast_alone_learned_selection']['mean_ms']:.2f} ms/frame on the same frames: "
              f"safe / learned {res['selection_cost_ratio']:.2f}x")
    for b in res["slow_alone"]:
        print(f"slow budget {b}    {res['slow_alone'][b]['mean_ms']:.2f} ms/call  ratio {res['slow_fast_ratio'][b]:.1f}"
              + ("  (default)" if int(b) == default_budget else ""))
    print(f"always-Query e2e {res['always_query_end_to_end']['mean_ms']:.2f} ms/frame")
    atomic_write_json(Path(args.out), res)
    print(f"wrote {args.out}")
    return res


if __name__ == "__main__":
    main()
