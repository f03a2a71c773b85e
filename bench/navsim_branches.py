"""navsim_like: how the fast and the slow branch differ, scene by scene (issue 16's complementarity figures).

For the trained branches in ``--branches`` (``fast`` and ``slow``, the slow one of either kind) on one split: each
branch's PDMS and components per scene, its latency per scene (inputs rendered, one thread), the per-scene oracle,
the shares of scenes where one branch beats the other by at least ``--margin`` PDMS, and the same per scenario
type and per driving command. For a perceive-and-plan slow branch also its perception against the truth at t0:
recall of true agents within / beyond 30 m (a detection within 2 m), precision, and light-state accuracy.

    .venv/bin/python bench/navsim_branches.py --branches runs/nv/branches --split navval --out F.json

Choose the slow branch on navval; read navtest once for the final configuration.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from asscg.adapters.navsim_like.adapter import NavsimAdapter, NavsimLikeBenchmark
from asscg.adapters.navsim_like.scene import COMMANDS, HIST
from asscg.adapters.navsim_like.store import SceneStore
from asscg.core.io import atomic_write_json


def perception_quality(branch, scene) -> dict:
    """Recall of the true agents (near: within 30 m of the ego), precision of the detections, lights right."""
    seen = branch.perceive(scene)
    true = scene.agent_xy[:, HIST] if scene.n_agents else np.zeros((0, 2))
    in_grid = ((true[:, 0] >= branch.cfg.grid_x[0]) & (true[:, 0] < branch.cfg.grid_x[1])
               & (true[:, 1] >= branch.cfg.grid_y[0]) & (true[:, 1] < branch.cfg.grid_y[1]))
    true = true[in_grid]
    d = np.linalg.norm(true[:, None] - seen.xy[None], axis=-1) if len(true) and len(seen.xy) else \
        np.full((len(true), len(seen.xy)), np.inf)
    found = d.min(1) < 2.0 if len(seen.xy) else np.zeros(len(true), bool)
    real = d.min(0) < 2.0 if len(true) else np.zeros(len(seen.xy), bool)
    near = np.linalg.norm(true, axis=1) < 30.0
    lights = scene.light_state[:, HIST]
    return {"n_true": int(len(true)), "n_seen": int(len(seen.xy)), "found_near": int(found[near].sum()),
            "true_near": int(near.sum()), "found_far": int(found[~near].sum()), "true_far": int((~near).sum()),
            "real": int(real.sum()), "lights_right": int((seen.light_state == lights).sum()),
            "lights": int(len(lights))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--branches", type=Path, required=True, help="folder with the trained fast and slow branches")
    ap.add_argument("--split", default="navval")
    ap.add_argument("--margin", type=float, default=1.0, help="PDMS points a win needs")
    ap.add_argument("--max-scenes", type=int, default=None)
    ap.add_argument("--scene-root", default=None)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    bench = NavsimLikeBenchmark(SceneStore(args.scene_root))
    adapter = NavsimAdapter(args.branches)
    scenes = bench.scenes(args.split)[:args.max_scenes]
    rows, quality = [], []
    for sc in scenes:
        scene = bench.load(sc)
        t0 = time.perf_counter()
        fast = adapter.run_fast(scene)[0]
        t1 = time.perf_counter()
        slow = adapter.run_slow(scene)
        t2 = time.perf_counter()
        f, s = bench.score(scene, fast), bench.score(scene, slow)
        rows.append({"scene_id": sc.scene_id, "type": sc.scenario_type, "command": COMMANDS[int(scene.command)],
                     "fast": f.score, "slow": s.score, "fast_ms": 1e3 * (t1 - t0), "slow_ms": 1e3 * (t2 - t1),
                     **{f"fast_{k}": v for k, v in f.components.items()},
                     **{f"slow_{k}": v for k, v in s.components.items()}})
        if adapter.slow.kind == "perceive_plan":
            quality.append(perception_quality(adapter.slow, scene))
    fast = np.array([r["fast"] for r in rows])
    slow = np.array([r["slow"] for r in rows])

    def summary(sel) -> dict:
        fs, ss = fast[sel], slow[sel]
        return {"n": int(sel.sum()), "fast": float(fs.mean()), "slow": float(ss.mean()),
                "oracle": float(np.maximum(fs, ss).mean()),
                "fast_wins": float(np.mean(fs >= ss + args.margin)),
                "slow_wins": float(np.mean(ss >= fs + args.margin))}

    every = np.ones(len(rows), bool)
    out = {"split": args.split, "branches": str(args.branches), "slow_kind": adapter.slow.kind,
           "margin": args.margin, "overall": summary(every),
           "components": {k: float(np.mean([r[k] for r in rows])) for k in rows[0]
                          if k.startswith(("fast_", "slow_")) and not k.endswith("_ms")},
           "ms_per_scene": {"fast": float(np.mean([r["fast_ms"] for r in rows])),
                            "slow": float(np.mean([r["slow_ms"] for r in rows]))},
           "per_type": {}, "per_command": {}}
    out["ms_per_scene"]["slow_over_fast"] = out["ms_per_scene"]["slow"] / out["ms_per_scene"]["fast"]
    for key, field in (("per_type", "type"), ("per_command", "command")):
        groups = defaultdict(list)
        for i, r in enumerate(rows):
            groups[r[field]].append(i)
        for name, idx in sorted(groups.items()):
            sel = np.zeros(len(rows), bool)
            sel[idx] = True
            out[key][name] = summary(sel)
    if quality:
        q = {k: sum(x[k] for x in quality) for k in quality[0]}
        out["perception"] = {"recall_near": q["found_near"] / max(q["true_near"], 1),
                             "recall_far": q["found_far"] / max(q["true_far"], 1),
                             "precision": q["real"] / max(q["n_seen"], 1),
                             "light_accuracy": q["lights_right"] / max(q["lights"], 1), **q}
    out["per_scene"] = rows
    atomic_write_json(args.out, out)
    o = out["overall"]
    print(f"{args.split} ({o['n']} scenes, slow {adapter.slow.kind}): fast {o['fast']:.2f}  slow {o['slow']:.2f}  "
          f"oracle {o['oracle']:.2f}  fast wins {o['fast_wins']:.1%}  slow wins {o['slow_wins']:.1%}  "
          f"ms/scene fast {out['ms_per_scene']['fast']:.1f} slow {out['ms_per_scene']['slow']:.1f} "
          f"({out['ms_per_scene']['slow_over_fast']:.1f}x)")
    if quality:
        print({k: round(v, 3) for k, v in out["perception"].items() if isinstance(v, float)})


if __name__ == "__main__":
    main()
