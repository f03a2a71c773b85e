"""Old-vs-new speed of the nuplan_like expert, slow planner and world, side by side in one process.

The base revision's ``asscg`` (``--base``, default the merge base with ``main``) is extracted with ``git archive``
into a temporary folder and imported as the package ``asscg_base`` (the nuplan_like modules import each other
relatively, so they stay within their own copy; both use this checkout's ``asscg.core``). Every workload then
runs alternately with the old and the new code, ``--repeat`` times each (the fastest run is kept), so a loaded
machine slows both alike; only the ratios are meant to be read. Per run it reports the wall time and, inside it,
the time spent in the expert's ``plan``, the slow planner's ``plan``, the world's ``step`` and their hot parts
(IDM rollouts, speed envelopes, proposal scores, corridor occupancy, box overlaps, path projections, route paths,
the slow planner's prediction, observations; ``TIMED``: perf_counter timers wrapped around them, inclusive, so
nested ones are also counted in their callers), and checks that old and new produced identical outputs.

Workloads (``--what``):

- ``collect``: labelling one training scene for the fast planner, expert-driven
  (``fastslow.training.collect_scene(bench, scene, 3, DeliberativePlanner(budget=2))``, default
  ``changing_lane/5`` of ``train``): the expert every frame, the slow planner every third frame;
- ``expert``: the expert rollout of a scene from scratch (what the benchmark caches), ``--scenes``;
- ``idm``: an ``idm`` episode (world + the IDM planner) of the same scenes.

    .venv/bin/python bench/nuplan_planner_speed.py --out bench/results/nuplan_planner_speed.json [--repeat 1]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def load_base(rev: str) -> str:
    """Extract ``rev:asscg`` as the package ``asscg_base`` and make it importable; returns the commit."""
    commit = subprocess.run(["git", "rev-parse", rev], cwd=REPO, capture_output=True, text=True,
                            check=True).stdout.strip()
    tmp = Path(tempfile.mkdtemp(prefix="asscg_base_"))
    tar = subprocess.run(["git", "archive", "--format=tar", commit, "asscg"], cwd=REPO, capture_output=True,
                         check=True).stdout
    tar_path = tmp / "base.tar"
    tar_path.write_bytes(tar)
    with tarfile.open(tar_path) as tf:
        tf.extractall(tmp, filter="data")
    (tmp / "asscg").rename(tmp / "asscg_base")
    sys.path.insert(0, str(tmp))
    return commit


class Timers:
    """Wraps methods and module functions with perf_counter timers (inclusive seconds and calls per label)."""

    def __init__(self):
        self.t: dict[str, float] = {}
        self.n: dict[str, int] = {}
        self._undo = []

    def _timed(self, orig, label: str):
        timers = self

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                timers.t[label] = timers.t.get(label, 0.0) + time.perf_counter() - t0
                timers.n[label] = timers.n.get(label, 0) + 1

        return timed

    def wrap(self, owner, name: str, label: str):
        """Time ``owner.name`` (a class's method, or a module's function: then also every module of the same
        package that imported that function object)."""
        orig = getattr(owner, name, None)
        if orig is None:
            return
        timed = self._timed(orig, label)
        owners = [owner]
        if not isinstance(owner, type):
            pkg = owner.__name__.split(".")[0]
            owners += [m for k, m in list(sys.modules.items()) if m is not None and m is not owner
                       and k.split(".")[0] == pkg and getattr(m, name, None) is orig]
        for o in owners:
            setattr(o, name, timed)
            self._undo.append((o, name, orig))

    def restore(self):
        for owner, name, orig in reversed(self._undo):
            setattr(owner, name, orig)
        self._undo.clear()


# (module, owner attribute or None for a module function, function, label): inclusive times, nested ones
# included in their callers. Of the entries of one label the last one that exists in a version is timed (the new
# code's speed envelope of the rollouts is _speed_envelope_list; its proposal scores _score_many; its
# separating-axis test, for the planners and the metrics alike, overlap_from_parts).
TIMED = [
    ("planners.expert", "ExpertPlanner", "plan", "expert_plan_s"),
    ("fastslow.slow_planner", "DeliberativePlanner", "plan", "slow_plan_s"),
    ("world.world", "NuplanLikeWorld", "step", "world_step_s"),
    ("world.geometry", None, "idm_rollout_arrays", "idm_rollout_arrays_s"),
    ("world.geometry", None, "speed_envelope", "speed_envelope_s"),
    ("world.geometry", None, "_speed_envelope_list", "speed_envelope_s"),
    ("world.geometry", None, "idm_rollout", "idm_rollout_s"),
    ("world.geometry", None, "route_path", "route_path_s"),
    ("world.geometry", "Path", "project_points", "project_points_s"),
    ("planners.expert", "ExpertPlanner", "_score", "score_s"),
    ("planners.expert", "ExpertPlanner", "_score_many", "score_s"),
    ("planners.expert", "ExpertPlanner", "_occupancy", "occupancy_s"),
    ("metrics.geometry", None, "oriented_boxes_overlap", "boxes_overlap_s"),
    ("metrics.geometry", None, "overlap_from_parts", "boxes_overlap_s"),
    ("fastslow.slow_planner", "DeliberativePlanner", "predict", "slow_predict_s"),
    ("world.observation", None, "build_observation", "build_observation_s"),
]


def modules(pkg: str) -> dict:
    m = lambda name: importlib.import_module(f"{pkg}.adapters.nuplan_like.{name}")  # noqa: E731
    return {"benchmark": m("benchmark"), "training": m("fastslow.training"), "slow": m("fastslow.slow_planner"),
            "expert": m("planners.expert"), "world": m("world.world"), "planners": m("planners")}


def _digest(obj) -> str:
    h = hashlib.sha256()
    if isinstance(obj, dict):
        for k in sorted(obj):
            h.update(k.encode() + np.ascontiguousarray(obj[k]).tobytes())
    else:
        for a in obj:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def prepare_collect(mods, scene: str, split: str):
    """The benchmark with the scene's expert record (the progress reference, one more expert rollout) ready:
    not part of the labelling."""
    from asscg.core.protocols import Scenario

    stype, seed = scene.split("/")
    bench = mods["benchmark"].NuplanLikeBenchmark(use_cache=False)
    sc = Scenario(scene, stype, int(seed), split)
    bench.expert_record(sc)
    return bench, sc


def run_collect(mods, bench, sc):
    t0 = time.perf_counter()
    data = mods["training"].collect_scene(bench, sc, 3, mods["slow"].DeliberativePlanner(budget=2))
    return time.perf_counter() - t0, _digest(data)


def run_expert(mods, scene: str):
    stype, seed = scene.split("/")
    t0 = time.perf_counter()
    rec = mods["benchmark"].NuplanLikeBenchmark(use_cache=False)._compute_expert(stype, int(seed))
    e = rec.ego
    return time.perf_counter() - t0, _digest([e.rear_axle_xy, e.heading, e.velocity_xy, e.acceleration_xy])


def run_idm(mods, scene: str):
    stype, seed = scene.split("/")
    gen = importlib.import_module(mods["world"].__name__.rsplit(".", 1)[0] + ".scenarios")
    t0 = time.perf_counter()
    world = mods["world"].NuplanLikeWorld(gen.generate(stype, int(seed)), scene)
    planner = mods["planners"].make_planner("idm")
    obs_mod = importlib.import_module(mods["world"].__name__.rsplit(".", 1)[0] + ".observation")
    while not world.done:
        world.step(planner.plan(obs_mod.build_observation(world)))
    return time.perf_counter() - t0, _digest([s.agent_xy for s in world.snapshots] + [s.ego_rear for s in
                                                                                      world.snapshots])


def timed_run(mods, what: str, scene: str, split: str) -> dict:
    ready = prepare_collect(mods, scene, split) if what == "collect" else None
    tm = Timers()
    pkg = mods["world"].__name__.split(".")[0]
    chosen = {}
    for module, owner, name, label in TIMED:  # of the entries of one label, the last that exists
        mod = importlib.import_module(f"{pkg}.adapters.nuplan_like.{module}")
        target = getattr(mod, owner) if owner else mod
        if getattr(target, name, None) is not None:
            chosen[label] = (target, name)
    for label, (target, name) in chosen.items():
        tm.wrap(target, name, label)
    try:
        if what == "collect":
            wall, digest = run_collect(mods, *ready)
        elif what == "expert":
            wall, digest = run_expert(mods, scene)
        else:
            wall, digest = run_idm(mods, scene)
    finally:
        tm.restore()
    return {"wall_s": wall, **tm.t, **{k[:-2] + "_calls": v for k, v in tm.n.items()}, "digest": digest}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="bench/results/nuplan_planner_speed.json")
    ap.add_argument("--base", default="", help="base revision (default: git merge-base HEAD main)")
    ap.add_argument("--what", default="collect,expert,idm")
    ap.add_argument("--collect-scene", default="changing_lane/5")
    ap.add_argument("--split", default="train")
    ap.add_argument("--scenes", default="near_multiple_vehicles/0,starting_left_turn/0")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    base = args.base or subprocess.run(["git", "merge-base", "HEAD", "main"], cwd=REPO, capture_output=True,
                                       text=True, check=True).stdout.strip()
    base_commit = load_base(base)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
    code = {"old": modules("asscg_base"), "new": modules("asscg")}
    rows = []
    for what in args.what.split(","):
        scenes = [args.collect_scene] if what == "collect" else args.scenes.split(",")
        for scene in scenes:
            runs = {"old": [], "new": []}
            for _ in range(max(1, args.repeat)):
                for version in ("old", "new"):  # alternately, so that the machine's load hits both
                    runs[version].append(timed_run(code[version], what, scene, args.split))
            best = {v: min(r, key=lambda x: x["wall_s"]) for v, r in runs.items()}
            row = {"what": what, "scene": scene, "old": best["old"], "new": best["new"],
                   "identical": best["old"]["digest"] == best["new"]["digest"] and
                   len({r["digest"] for rr in runs.values() for r in rr}) == 1}
            row["speedup"] = {k: best["old"][k] / best["new"][k] for k in best["old"]
                              if k.endswith("_s") and best["new"].get(k)}
            rows.append(row)
            print(f"{what:8s} {scene:32s} old {best['old']['wall_s']:7.2f} s  new {best['new']['wall_s']:7.2f} s  "
                  f"x{row['speedup']['wall_s']:.2f}  identical={row['identical']}", flush=True)
            for k, ratio in row["speedup"].items():
                if k != "wall_s":
                    print(f"    {k[:-2]:22s} old {best['old'][k]:7.2f} s  new {best['new'][k]:7.2f} s  x{ratio:.2f}",
                          flush=True)
    out = {"base": base_commit, "head": head, "rows": rows, "load_average_1min": os.getloadavg()[0],
           "cpu_count": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
