"""How predictable is the deliberative planner's decision from what the prompt says? A ceiling probe for the
driving LM (issue 17): the distillation pairs' prompts parsed back into numbers, a small MLP trained on the same
train pairs, its decision agreement (lane target, yield and stop all equal) measured on the same val frames as the
driving LM. A model that reads the prompt as numbers instead of tokens shows how much of the decision the prompt
carries; the gap to the driving LM is what the language model loses in reading it.

    python bench/llm_decision_probe.py --train-per-type 20 --stride 6 --val-per-type 2 --val-stride 5 \
        --out bench/results/nuplan_llm_probe.json

The pairs come from the distillation cache (``collect_pairs``: they are labelled first if missing).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from asscg.adapters.nuplan_like.fastslow.slow_planner import LANES, RISKS
from asscg.adapters.nuplan_like.llm.distill import spread_frames, collect_pairs, majority_agreement
from asscg.adapters.nuplan_like.llm.grammar import parse_answer
from asscg.core.io import atomic_write_json

KINDS = ("car", "truck", "ped", "cyc")
LIGHTS = ("green", "yellow", "red")
N_AGENTS = 8


def _kv(tokens: list[str]) -> dict[str, float]:
    out = {}
    for t in tokens:
        if "=" in t:
            k, v = t.split("=", 1)
            try:
                out[k] = float(v)
            except ValueError:
                pass
    return out


def features(prompt: str) -> np.ndarray:
    """The prompt's numbers as one fixed-length vector (units as printed: m, m/s, degrees)."""
    lines = prompt.splitlines()
    by_head = {}
    for ln in lines:
        by_head.setdefault(ln.split(" ", 1)[0], []).append(ln)
    ego = _kv(by_head["ego"][0].split()[1:])
    x = [ego.get("v", 0), ego.get("a", 0), ego.get("limit", 0), ego.get("d", 0)]
    targets = [t.split("=")[0] for t in by_head["targets"][0].split()[1:]]
    x += [float(t in targets) for t in LANES]
    route = by_head["route"][0].split()[1:]
    turns = {tok.split(":")[0]: float(tok.split(":")[1]) for tok in route if ":" in tok}
    x += [turns.get(k, 0.0) for k in ("25m", "50m", "100m")] + [_kv(route).get("limit", 0.0)]
    light = by_head["lights"][0][len("lights "):]
    first = light.split(";")[0].split() if light != "none" else []
    x += [float(bool(first) and first[0] == s) for s in LIGHTS]
    kv = _kv(first)
    x += [kv.get("s", 100.0), kv.get("d", 0.0)]
    walks = by_head["crosswalks"][0].split()[1:]
    x += [_kv(walks[:1]).get("s", 100.0) if walks else 100.0]
    lanes = {ln.split()[1]: ln.split()[2:] for ln in by_head.get("lane", [])}  # prompt version 4
    for name in LANES:
        tok = lanes.get(name, [])
        for part in ("lead", "rear"):
            rest = tok[tok.index(part) + 1:] if part in tok else []
            kv = _kv(rest[:2]) if rest and rest[0] != "none" else {}
            x += [float(bool(kv)), kv.get("s", 0.0), kv.get("v", 0.0)]
        for part in ("plan", "yield"):  # the lane's full-speed (and yielding) plan summary
            rest = tok[tok.index(part) + 1:tok.index(part) + 4] if part in tok else []
            kv = _kv(rest)
            risk = next((t.split("=")[1] for t in rest if t.startswith("risk=")), None)
            x += [float(bool(rest)), kv.get("reach", 0.0), kv.get("end", 0.0)] + [float(risk == r) for r in RISKS]
    rows = [ln for ln in lines if ln.split(" ", 1)[0] in KINDS]
    for i in range(N_AGENTS):
        if i < len(rows):
            tok = rows[i].split()
            kv = _kv(tok[1:])
            x += [1.0] + [float(tok[0] == k) for k in KINDS] + [kv.get("s", 0), kv.get("d", 0), kv.get("v", 0),
                                                               kv.get("h", 0)]
        else:
            x += [0.0] * (1 + len(KINDS) + 4)
    return np.asarray(x, np.float32)


def decision(answer: str) -> tuple[str, bool, bool]:
    return parse_answer(answer).decision


def train_probe(xs: np.ndarray, ys: np.ndarray, n_classes: int, seed: int, epochs: int = 300,
                hidden: int = 128) -> tuple[torch.nn.Module, np.ndarray, np.ndarray]:
    """An MLP classifier of the decision key; returns it with the feature mean and std it normalises by."""
    torch.manual_seed(seed)
    mean, std = xs.mean(0), xs.std(0) + 1e-3
    net = torch.nn.Sequential(torch.nn.Linear(xs.shape[1], hidden), torch.nn.GELU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.GELU(), torch.nn.Linear(hidden, n_classes))
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3, weight_decay=1e-3)
    x = torch.tensor((xs - mean) / std)
    y = torch.tensor(ys)
    rng = np.random.default_rng(seed)
    for _ in range(epochs):
        for idx in np.array_split(rng.permutation(len(x)), max(1, len(x) // 128)):
            loss = torch.nn.functional.cross_entropy(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()
    return net, mean, std


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-per-type", type=int, default=20)
    ap.add_argument("--stride", type=int, default=6)
    ap.add_argument("--val-per-type", type=int, default=2)
    ap.add_argument("--val-stride", type=int, default=5)
    ap.add_argument("--max-val-frames", type=int, default=280)
    ap.add_argument("--budget", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", default="bench/results/nuplan_llm_probe.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    train = collect_pairs("train", args.train_per_type, args.stride, args.budget)
    val = spread_frames(collect_pairs("val", args.val_per_type, args.val_stride, args.budget), args.max_val_frames)
    keys = sorted({decision(p["answer"]) for p in train + val})
    xs = np.stack([features(p["prompt"]) for p in train])
    ys = np.asarray([keys.index(decision(p["answer"])) for p in train])
    xv = np.stack([features(p["prompt"]) for p in val])
    yv = np.asarray([keys.index(decision(p["answer"])) for p in val])
    runs = []
    for seed in range(args.seeds):
        net, mean, std = train_probe(xs, ys, len(keys), seed)
        with torch.no_grad():
            pv = net(torch.tensor((xv - mean) / std)).argmax(1).numpy()
            pt = net(torch.tensor((xs - mean) / std)).argmax(1).numpy()
        runs.append({"seed": seed, "val_agreement": float((pv == yv).mean()),
                     "train_agreement": float((pt == ys).mean()),
                     "val_lane": float(np.mean([keys[a][0] == keys[b][0] for a, b in zip(pv, yv)])),
                     "val_yield_stop": float(np.mean([keys[a][1:] == keys[b][1:] for a, b in zip(pv, yv)]))})
    agree = [r["val_agreement"] for r in runs]
    out = {"what": "MLP on the prompt's numbers -> (lane, yield, stop) of the deliberative planner; decision "
                   "agreement on the val frames the driving LM is measured on",
           "command": "python bench/llm_decision_probe.py " + " ".join(
               f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()),
           "n_train": len(train), "n_val": len(val), "classes": [list(k) for k in keys],
           "majority_agreement_val": majority_agreement(train, val),
           "val_agreement_mean": float(np.mean(agree)), "val_agreement_std": float(np.std(agree)),
           "runs": runs, "wall_s": round(time.time() - t0, 1)}
    atomic_write_json(args.out, out)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
