"""navsim_like: the perceive-and-plan slow branch's decode threshold, measured on navval (issue 16).

For a trained branch (``--branches``/slow) on every ``--every``-th navval scene: the perception net runs once per
scene, then for each objectness threshold the detections are decoded, PDM-Closed plans on the perceived scene and
the plan is scored (PDMS); also recall of the true agents (a detection within 2 m; near: within 30 m) and
precision. Writes ``--out`` (JSON).

    .venv/bin/python bench/navsim_perception_threshold.py --branches runs/nvp/branches --every 2 \
        --out bench/results/navsim_perception_threshold.json
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from asscg.adapters.navsim_like.adapter import NavsimLikeBenchmark
from asscg.adapters.navsim_like.pdms import scene_lane_map
from asscg.adapters.navsim_like.perception import batch_inputs, decode, load_perception, perceived_scene, \
    perception_inputs
from asscg.adapters.navsim_like.planners import pdm_closed
from asscg.adapters.navsim_like.scene import HIST
from asscg.core.io import atomic_write_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--branches", type=Path, required=True)
    ap.add_argument("--split", default="navval")
    ap.add_argument("--every", type=int, default=2, help="every N-th scene of the split")
    ap.add_argument("--thresholds", default="0.1,0.15,0.2,0.25,0.3,0.4")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    branch = load_perception(args.branches / "slow")
    bench = NavsimLikeBenchmark()
    outputs = []
    for sc in bench.scenes(args.split)[::args.every]:
        scene = bench.load(sc)
        with torch.inference_mode():
            cells, lights = branch.net(*batch_inputs([perception_inputs(scene, branch.cfg, branch.renderer)])[:5])
        outputs.append((scene, cells[0].numpy(), lights[0, :len(scene.light_xy)].numpy()))
    rows = []
    for th in (float(t) for t in args.thresholds.split(",")):
        cfg = dataclasses.replace(branch.cfg, threshold=th)
        found = total = real = seen_n = near_found = near_total = 0
        scores = []
        for scene, cells, lights in outputs:
            seen = decode(cells, lights, cfg)
            true = scene.agent_xy[:, HIST] if scene.n_agents else np.zeros((0, 2))
            true = true[(true[:, 0] >= cfg.grid_x[0]) & (true[:, 0] < cfg.grid_x[1])
                        & (true[:, 1] >= cfg.grid_y[0]) & (true[:, 1] < cfg.grid_y[1])]
            d = np.linalg.norm(true[:, None] - seen.xy[None], axis=-1)
            hit = d.min(1) < 2.0 if len(seen.xy) else np.zeros(len(true), bool)
            ok = d.min(0) < 2.0 if len(true) else np.zeros(len(seen.xy), bool)
            near = np.linalg.norm(true, axis=1) < 30.0
            found, total, real, seen_n = found + hit.sum(), total + len(true), real + ok.sum(), seen_n + len(seen.xy)
            near_found, near_total = near_found + hit[near].sum(), near_total + near.sum()
            scores.append(bench.score(scene, pdm_closed(perceived_scene(scene, seen), scene_lane_map(scene))).score)
        rows.append({"threshold": th, "slow_pdms": float(np.mean(scores)),
                     "recall_near": float(near_found / max(near_total, 1)), "recall": float(found / max(total, 1)),
                     "precision": float(real / max(seen_n, 1))})
        print({k: round(v, 3) for k, v in rows[-1].items()}, flush=True)
    atomic_write_json(args.out, {"command": "python bench/navsim_perception_threshold.py "
                                            f"--branches {args.branches} --split {args.split} --every {args.every}",
                                 "n_scenes": len(outputs), "rows": rows})


if __name__ == "__main__":
    main()
