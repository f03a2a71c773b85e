"""navsim_like trajectory heads: the same branch trained on the same navtrain scenes with the MLP head and with the
truncated-diffusion head, scored on navtest (branch PDMS, sub-metrics, latency per scene). Writes OUT/heads.json.

    .venv/bin/python bench/navsim_heads.py --out runs/navsim_heads --branch fast --epochs 30
    .venv/bin/python bench/navsim_heads.py --out runs/navsim_heads --heads mlp,diffusion --mlp-stem RUN/branches/fast
"""

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from asscg.adapters.navsim_like.adapter import NavsimLikeBenchmark
from asscg.adapters.navsim_like.camera import CameraConfig, Renderer
from asscg.adapters.navsim_like.options import NavsimLikeOptions
from asscg.adapters.navsim_like.store import SceneStore
from asscg.adapters.navsim_like.train_branch import load_branch, run_branch, train_branch
from asscg.core.io import atomic_write_json


def score_branch(bench, model, scenes):
    r = Renderer(CameraConfig(model.cfg.img_w, model.cfg.img_h))
    rows, lat = [], []
    for sc in scenes:
        scene = bench.load(sc)
        t0 = time.perf_counter()
        poses = run_branch(model, r, scene)[0]
        lat.append(time.perf_counter() - t0)
        res = bench.score(scene, poses)
        rows.append({"score": res.score, **res.components})
    return {k: float(np.mean([x[k] for x in rows])) for k in rows[0]} | {"ms_per_scene": 1000 * float(np.mean(lat)),
                                                                        "per_scene": [x["score"] for x in rows]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--branch", default="fast")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--heads", default="mlp,diffusion")
    ap.add_argument("--mlp-stem", type=Path, default=None, help="use this trained MLP-head checkpoint stem")
    args = ap.parse_args()
    torch.set_num_threads(1)
    store = SceneStore()
    train = list(store.load("navtrain").values())
    bench = NavsimLikeBenchmark(store)
    test = bench.scenes("navtest")
    out = {"branch": args.branch, "epochs": args.epochs, "n_train": len(train), "n_test": len(test), "heads": {}}
    for head in args.heads.split(","):
        t0 = time.perf_counter()
        stem = args.out / f"{args.branch}_{head}"
        if head == "mlp" and args.mlp_stem:  # an already trained MLP-head branch (e.g. the demo's, same data)
            stem = args.mlp_stem
        else:
            stem = train_branch(args.branch, train, args.out, epochs=args.epochs, head=head,
                                batch_size=NavsimLikeOptions().batch_size,
                                stem_name=f"{args.branch}_{head}")
        train_s = time.perf_counter() - t0
        res = score_branch(bench, load_branch(stem, args.branch), test)
        out["heads"][head] = {"train_s": train_s, **res}
        print(head, {k: round(v, 4) for k, v in res.items() if k != "per_scene"}, f"train {train_s:.0f} s", flush=True)
    if set(out["heads"]) == {"mlp", "diffusion"}:  # paired over the same navtest scenes
        d = np.array(out["heads"]["diffusion"]["per_scene"]) - np.array(out["heads"]["mlp"]["per_scene"])
        out["diffusion_minus_mlp"] = {"mean": float(d.mean()), "se": float(d.std(ddof=1) / np.sqrt(len(d)))}
        print("diffusion - mlp:", out["diffusion_minus_mlp"])
    atomic_write_json(args.out / "heads.json", out)


if __name__ == "__main__":
    main()
