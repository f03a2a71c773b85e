"""Per-scene labelling and per-sample training cost of the nuplan_like fast planner (issue 14), to plan a training
run: five train scenes of different types labelled expert-driven (round 0, with the scene's expert rollout, in an
empty cache) and driven by the committed 15-per-type candidate with the safe mode selection (round 1), one core;
then one epoch of stage (i) and of stage (iii) on those samples (repeated 8 times) with 1 and 2 torch threads.

    python bench/nuplan_training_cost.py --out bench/results/nuplan_training_cost.json
"""
import argparse
import json
import os
import tempfile
import time

import numpy as np
import torch

from asscg.adapters.nuplan_like.fastslow import training as T
from asscg.adapters.nuplan_like.fastslow import features as fx
from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter
from asscg.adapters.nuplan_like.fastslow.fast_model import FastPlanner, FastPlannerConfig
from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner, GUIDANCE_DIM
from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
from asscg.core.io import atomic_write_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench/results/nuplan_training_cost.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="asscg_cost_") as cache:  # uncached expert rollouts, removed after
        os.environ["ASSCG_CACHE"] = cache
        measure(args.out)


def measure(out_path: str) -> None:
    torch.set_num_threads(1)
    scenes = T.split_scenes("train", 60)
    pick = [scenes[i] for i in (0, 61, 185, 430, 700)]  # several types
    spec = fx.feature_spec(2)
    out = {"scenes": [sc.scene_id for sc in pick], "stride": 3, "slow_budget": 8, "feature_version": 2}
    drv = FastSlowAdapter(slow_budget=8, mode_selection="safe")  # the committed (15-per-type, v2) planner
    data = []
    for tag, driver in (("round0", None), ("round1", drv)):
        t = time.time()
        for sc in pick:
            t1 = time.time()
            data.append(T.collect_scene(NuplanLikeBenchmark(), sc, 3, DeliberativePlanner(budget=8), driver, None,
                                        spec))
            print(tag, sc.scene_id, round(time.time() - t1, 2), flush=True)
        out[f"{tag}_s_per_scene"] = (time.time() - t) / len(pick)
    cat = {k: np.concatenate([d[k] for d in data] * 8) for k in data[0]}
    out["samples_timed"] = int(len(cat["frame"]))
    cat["episode"] = np.repeat(np.arange(len(data) * 8), [len(d["frame"]) for d in data] * 8).astype(np.int32)
    n = len(cat["frame"])
    cfg = T.FastTrainConfig(feature_version=2, batch_size=64, out=os.path.join(os.environ["ASSCG_CACHE"], "x"))
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for guided in (False, True):
            model = FastPlanner(FastPlannerConfig(d_model=64, guidance_dim=GUIDANCE_DIM, feature_version=2))
            t = time.time()
            T.train_stage(model, cat, cfg, guided=guided, epochs=1)
            ms = 1000 * (time.time() - t) / n
            out[f"ms_per_sample_epoch_{'iii' if guided else 'i'}_threads{threads}"] = ms
            print(threads, guided, round(ms, 3), flush=True)
    out["command"] = "python bench/nuplan_training_cost.py --out " + out_path
    atomic_write_json(out_path, out)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
