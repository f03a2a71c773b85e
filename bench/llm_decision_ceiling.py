"""How much of the deliberative planner's decision is its sensor noise? The ceiling of the driving LM's decision
agreement (issue 17).

The deliberative planner perceives the agents with noise (std 2 % of the range, drawn per scene and frame) and
plans on what it perceived; the prompt a language model reads is the noise-free observation. So no model of the
prompt can know the draw behind a label, and the agreement any such model can reach is bounded by how often the
planner agrees with itself under another draw. On the val frames the driving LM is measured on (idm-driven
episodes, every ``--stride``-th frame, evenly spread to ``--max-frames``), per frame: the decision key
(lane target, yield, stop) of the planner as labelled (noise seed 0), under ``--draws`` other noise draws, and
without noise. Reported: the mean agreement of another draw with the label (``self_agreement``), of the most
frequent key over the other draws (``modal_agreement``: what a perfect model of the noise distribution would
answer) and of the noise-free planner (``noise_free_agreement``).

    python bench/llm_decision_ceiling.py --out bench/results/nuplan_llm_ceiling.json
"""

from __future__ import annotations

import argparse
import collections
import json
import time

import numpy as np

from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner
from asscg.adapters.nuplan_like.fastslow.training import split_scenes
from asscg.adapters.nuplan_like.llm.distill import collect_pairs, drive_and_tap, spread_frames
from asscg.adapters.nuplan_like.llm.grammar import answer_of_decision, parse_answer
from asscg.core.io import atomic_write_json


def key_of(planner: DeliberativePlanner, obs) -> tuple[str, bool, bool]:
    return answer_of_decision(planner.plan(obs)).decision


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val")
    ap.add_argument("--per-type", type=int, default=2)
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--max-frames", type=int, default=280)
    ap.add_argument("--budget", type=int, default=2)
    ap.add_argument("--draws", type=int, default=4)
    ap.add_argument("--out", default="bench/results/nuplan_llm_ceiling.json")
    args = ap.parse_args()
    t0 = time.time()
    planners = ([DeliberativePlanner(budget=args.budget)]
                + [DeliberativePlanner(budget=args.budget, noise_seed=k) for k in range(1, args.draws + 1)]
                + [DeliberativePlanner(budget=args.budget, noise_per_m=0.0)])
    rows: list[dict] = []
    for sc in split_scenes(args.split, args.per_type):
        rows += drive_and_tap(sc, "idm", args.stride, lambda obs: {"scene_id": obs.scene_id, "frame": int(obs.frame),
                                                                   "keys": [key_of(p, obs) for p in planners]})
    # the labels are exactly the distillation pairs' answers (same episodes, same draws)
    pairs = collect_pairs(args.split, args.per_type, args.stride, args.budget)
    recorded = [parse_answer(p["answer"]).decision for p in pairs]
    if recorded != [tuple(r["keys"][0]) for r in rows]:
        raise SystemExit("the labels differ from the cached distillation pairs")
    rows = spread_frames(rows, args.max_frames)
    label = [tuple(r["keys"][0]) for r in rows]
    draws = [[tuple(k) for k in r["keys"][1:-1]] for r in rows]
    free = [tuple(r["keys"][-1]) for r in rows]
    self_agree = np.mean([[d == lab for d in ds] for lab, ds in zip(label, draws)])
    modal = [collections.Counter(ds).most_common(1)[0][0] for ds in draws]
    top = collections.Counter(label).most_common(1)[0][0]
    out = {
        "what": "agreement of the deliberative planner's decision key (lane, yield, stop) with itself under other "
                "sensor-noise draws: the ceiling of a model that reads the noise-free prompt",
        "command": "python bench/llm_decision_ceiling.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
        "n_frames": len(rows), "draws": args.draws,
        "self_agreement": float(self_agree),
        "modal_agreement": float(np.mean([m == lab for m, lab in zip(modal, label)])),
        "noise_free_agreement": float(np.mean([f == lab for f, lab in zip(free, label)])),
        "lane_self_agreement": float(np.mean([[d[0] == lab[0] for d in ds] for lab, ds in zip(label, draws)])),
        "yield_stop_self_agreement": float(np.mean([[d[1:] == lab[1:] for d in ds] for lab, ds in zip(label, draws)])),
        "majority_agreement": float(np.mean([lab == top for lab in label])),  # the frames' own most frequent key
        "frames_all_draws_agree": float(np.mean([len(set(ds) | {lab}) == 1 for lab, ds in zip(label, draws)])),
        "wall_s": round(time.time() - t0, 1),
    }
    atomic_write_json(args.out, out)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
