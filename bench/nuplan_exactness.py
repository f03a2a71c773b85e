"""Bit-exactness of the nuplan_like planners and world across code versions: hashes of full episodes.

For the first ``train`` scene of every scenario type (``--per-type`` to take more) it records, with the code of
the checkout it runs in:

- ``expert_record``: the benchmark's expert rollout computed from scratch (no cache read or written): accepted
  attempt, rejections and every ``EgoStates`` array (what ``~/.cache/asscg/nuplan_like/expert`` stores);
- ``expert``: the expert driving the episode through the core's frame step (``PlannerAdapter``, row ``never``):
  per-frame hashes of the world's snapshots (agents, ego, plan), the score and its components;
- ``idm``: the same for the ``idm`` reference planner;
- ``fastslow_always``: the suite's fast-slow adapter (trained weights, slow budget 2) under ``always``: the states,
  the score, and per frame the guidance latent and intent the slow planner answered;
- ``collect``: (``--collect``, default ``changing_lane/5`` of ``train``) the fast planner's training labels of one
  expert-driven scene (``fastslow.training.collect_scene`` with stride 3, slow budget 2): every array.

Record with the base code, then with the changed code, and compare::

    git worktree add /tmp/base <base-commit>
    (cd /tmp/base && PYTHONPATH=/tmp/base .venv/bin/python /path/to/bench/nuplan_exactness.py --out base.json)
    .venv/bin/python bench/nuplan_exactness.py --out new.json --compare base.json

Exit status 1 if any hash differs (the first differing frame of each episode is printed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

if __name__ == "__main__" and "--no-path" not in sys.argv:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _h(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, str):
            h.update(a.encode())
        elif a is None:
            h.update(b"None")
        else:
            a = np.ascontiguousarray(a)
            h.update(str(a.dtype).encode() + str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()[:24]


def _snap_hash(s) -> str:
    return _h(np.float64(s.time_s), s.ego_rear, s.ego_center, np.float64(s.ego_heading), np.float64(s.ego_speed),
              s.ego_vel, s.ego_acc, np.float64(s.ego_yaw_rate), np.float64(s.ego_steering), s.ego_lane, s.agent_xy,
              s.agent_heading, s.agent_vel, json.dumps(s.lights, sort_keys=True), s.plan_xy)


def _episode_summary(bench, ep) -> dict:
    world = bench.world
    res = bench.score()
    return {"frames": [_snap_hash(s) for s in world.snapshots],
            "score": float(res.score).hex(),
            "components": {k: float(v).hex() for k, v in sorted(res.components.items())},
            "per_frame": _h(*[np.asarray(res.per_frame[k], np.float64) for k in sorted(res.per_frame)]),
            "red_light_violations": len(world.red_light_violations),
            "background_collisions": len(world.background_collisions),
            "failed": bool(ep.failed), "reason": ep.result.reason if ep.result is not None else ""}


def run_planner(bench, sc, planner: str) -> dict:
    from asscg.adapters.nuplan_like.planners import PlannerAdapter, make_planner
    from asscg.core.policies import make_policy
    from asscg.core.stepper import EpisodeStepper, run_stepper

    adapter = PlannerAdapter(make_planner(planner), bench.privileged_state)
    ep = run_stepper(EpisodeStepper(bench, adapter, sc, policy_name="never").start(), make_policy("never"))
    return _episode_summary(bench, ep)


def run_fastslow(bench, sc) -> dict:
    from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter
    from asscg.core.policies import make_policy
    from asscg.core.stepper import EpisodeStepper, run_stepper

    ad = FastSlowAdapter(slow_budget=2)
    answers = []
    query = ad.query_slow

    def recording(obs, tokens):
        g = query(obs, tokens)
        d = g.payload
        answers.append(_h(np.asarray(g.latent), g.intent, d.s, d.v, np.float64(d.value), d.path.xy))
        return g

    ad.query_slow = recording
    ep = run_stepper(EpisodeStepper(bench, ad, sc, policy_name="always").start(), make_policy("always"))
    out = _episode_summary(bench, ep)
    out["latents"] = answers
    return out


def expert_record(stype: str, seed: int) -> dict:
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark

    rec = NuplanLikeBenchmark(use_cache=False)._compute_expert(stype, seed)
    e = rec.ego
    return {"attempt": rec.attempt, "rejected": rec.rejected, "exhausted": rec.exhausted,
            "red_light_violations": rec.red_light_violations,
            "ego": _h(e.time_s, e.rear_axle_xy, e.center_xy, e.heading, e.velocity_xy, e.acceleration_xy, e.yaw_rate,
                      np.float64(e.length), np.float64(e.width), np.float64(e.rear_axle_to_center))}, rec


def collect(scene: str, split: str) -> dict:
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
    from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner
    from asscg.adapters.nuplan_like.fastslow.training import collect_scene
    from asscg.core.protocols import Scenario

    stype, seed = scene.split("/")
    bench = NuplanLikeBenchmark(use_cache=False)
    sc = Scenario(scene, stype, int(seed), split)
    data = collect_scene(bench, sc, 3, DeliberativePlanner(budget=2))
    return {k: _h(np.asarray(v)) for k, v in sorted(data.items())}


def record(args) -> dict:
    import torch

    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark

    torch.set_num_threads(1)
    scenes, seen = [], {}
    for sc in NuplanLikeBenchmark().scenarios(args.split):
        if seen.get(sc.scenario_type, 0) < args.per_type:
            seen[sc.scenario_type] = seen.get(sc.scenario_type, 0) + 1
            scenes.append(sc)
    if args.types:
        scenes = [s for s in scenes if s.scenario_type in args.types.split(",")]
    out = {"split": args.split, "scenes": {}}
    for sc in scenes:
        t0 = time.perf_counter()
        rows, rec = expert_record(sc.scenario_type, int(sc.seed))
        row = {"expert_record": rows}
        bench = NuplanLikeBenchmark(use_cache=False)
        bench._expert_mem[f"{sc.scenario_type}/{int(sc.seed)}"] = rec  # the record just computed
        if "expert" in args.what:
            row["expert"] = run_planner(bench, sc, "expert")
        if "idm" in args.what:
            row["idm"] = run_planner(bench, sc, "idm")
        if "fastslow" in args.what:
            row["fastslow_always"] = run_fastslow(bench, sc)
        out["scenes"][sc.scene_id] = row
        print(f"{sc.scene_id:64s} {time.perf_counter() - t0:6.1f} s  expert {row.get('expert', {}).get('score')}",
              flush=True)
    if args.collect:
        t0 = time.perf_counter()
        out["collect"] = {args.collect: collect(args.collect, args.split)}
        print(f"collect {args.collect}: {time.perf_counter() - t0:.1f} s", flush=True)
    return out


def compare(new: dict, base: dict, partial: bool = False) -> int:
    bad, n_frames, n_eps, n_lat = 0, 0, 0, 0
    for sid, row in base["scenes"].items():
        mine = new["scenes"].get(sid)
        if mine is None and partial:
            continue
        if mine is None:
            print(f"MISSING {sid}")
            bad += 1
            continue
        for what, ref in row.items():
            got = mine.get(what)
            if got is None and partial:
                continue
            if got is None:
                print(f"MISSING {sid} {what}")
                bad += 1
                continue
            n_eps += 1
            if "frames" in ref:
                n_frames += len(ref["frames"])
                diff = [i for i, (a, b) in enumerate(zip(ref["frames"], got["frames"])) if a != b]
                if diff or len(ref["frames"]) != len(got["frames"]):
                    print(f"DIFF {sid} {what}: first differing snapshot {diff[:1]} of {len(ref['frames'])}")
            if "latents" in ref:
                n_lat += len(ref["latents"])
                diff = [i for i, (a, b) in enumerate(zip(ref["latents"], got["latents"])) if a != b]
                if diff:
                    print(f"DIFF {sid} {what}: first differing slow answer {diff[:1]}")
            if got != ref:
                keys = [k for k in ref if ref[k] != got.get(k)]
                print(f"DIFF {sid} {what}: {keys}")
                bad += 1
    for scene, ref in base.get("collect", {}).items():
        got = new.get("collect", {}).get(scene)
        if got is None and partial:
            continue
        n_eps += 1
        if got != ref:
            print(f"DIFF collect {scene}: {[k for k in ref if got is None or ref[k] != got.get(k)]}")
            bad += 1
    print(f"compared {n_eps} episodes/records of {len(new['scenes'])} scenes, {n_frames} snapshots, {n_lat} slow "
          f"answers: {'ALL EQUAL' if not bad else f'{bad} DIFFER'}")
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--compare", help="a recording of the base code to compare with")
    ap.add_argument("--split", default="train")
    ap.add_argument("--per-type", type=int, default=1)
    ap.add_argument("--types", default="", help="comma-separated subset of scenario types")
    ap.add_argument("--what", default="expert,idm,fastslow")
    ap.add_argument("--collect", default="changing_lane/5", help="a scene for collect_scene ('' to skip)")
    ap.add_argument("--load", action="store_true", help="read --out instead of recording (compare only)")
    ap.add_argument("--partial", action="store_true", help="compare only what --out recorded (--types, --what)")
    ap.add_argument("--no-path", action="store_true", help="import asscg from PYTHONPATH, not this checkout")
    args = ap.parse_args(argv)
    if args.load:
        out = json.loads(Path(args.out).read_text())
    else:
        out = record(args)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    if args.compare:
        return compare(out, json.loads(Path(args.compare).read_text()), args.partial)
    return 0


if __name__ == "__main__":
    sys.exit(main())
