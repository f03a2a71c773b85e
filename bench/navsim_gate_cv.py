"""navsim_like gate settings by cross-validation over the navval rollout seeds (navtest is never read).

Both branches of a trained run score every navval scene once. The rollout seeds are dealt round-robin into
``--folds`` folds (default: one fold per seed), so the snapshots of one rollout never sit on both sides; for each
fold (train on the other folds' scenes, score on its own) and each training seed, the SL gate is fitted and GRPO
(the preset's settings) is run from it at every lambda_slow. Prints held-out PDMS and slow usage per setting;
writes OUT/gate_cv.json.

    .venv/bin/python bench/navsim_gate_cv.py --models RUN/models --out runs/navsim_gate_cv --lambdas 0,0.003,0.01
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from asscg.adapters.navsim_like.adapter import NavsimAdapter, NavsimLikeBenchmark
from asscg.adapters.navsim_like.gate import SceneSample, _arrays, fit_gate_rl, fit_gate_sl
from asscg.adapters.navsim_like.run import branch_scores
from asscg.adapters.navsim_like.store import SceneStore
from asscg.core.gate_io import GateBatch
from asscg.core.io import atomic_write_json


def p_slow(model, samples: list[SceneSample]) -> np.ndarray:
    with torch.no_grad():
        logits, _ = model(GateBatch.from_episodes([_arrays(s, 0) for s in samples]))
    return torch.softmax(logits[:, 0], -1)[:, 1].numpy()


def scored(samples: list[SceneSample], slow: np.ndarray) -> tuple[float, float]:
    """(mean PDMS, slow share) of choosing slow where ``slow`` is True."""
    return float(np.mean([s.slow if x else s.fast for s, x in zip(samples, slow)])), float(np.mean(slow))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path("runs/navsim_gate_cv"))
    ap.add_argument("--lambdas", default="0,0.003,0.01")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--folds", type=int, default=0, help="number of folds (0: one per navval rollout seed)")
    ap.add_argument("--consistency", action="store_true", help="gate cues include the fast plan's consistency")
    args = ap.parse_args()
    torch.set_num_threads(1)
    samples = branch_scores(NavsimLikeBenchmark(SceneStore()), NavsimAdapter(args.models, args.consistency), "navval")
    seed_of = lambda s: s.scene_id.split("/")[1]  # noqa: E731  (scene ids are TYPE/SEED/T0)
    seeds = sorted({seed_of(s) for s in samples}, key=int)
    n_folds = args.folds or len(seeds)
    if not 2 <= n_folds <= len(seeds):
        ap.error(f"--folds must be between 2 and the {len(seeds)} navval seeds, got {n_folds}")
    fold_of = {sd: i % n_folds for i, sd in enumerate(seeds)}
    folds = list(range(n_folds))
    lambdas = [float(x) for x in args.lambdas.split(",")]
    res: dict[str, list] = {"fast": [], "slow": [], "sl": [], **{f"rl_{lam:g}": [] for lam in lambdas}}
    for held in folds:
        train = [s for s in samples if fold_of[seed_of(s)] != held]
        test = [s for s in samples if fold_of[seed_of(s)] == held]
        res["fast"].append(scored(test, np.zeros(len(test), bool)))
        res["slow"].append(scored(test, np.ones(len(test), bool)))
        for seed in range(args.seeds):
            sl, _ = fit_gate_sl(train, seed=seed)
            res["sl"].append(scored(test, p_slow(sl, test) > 0.5))
            for lam in lambdas:
                model, _ = fit_gate_rl(train, sl, lambda_slow=lam, rounds=args.rounds, seed=seed)
                res[f"rl_{lam:g}"].append(scored(test, p_slow(model, test) > 0.5))
    summary = {k: {"pdms": float(np.mean([v[0] for v in vals])), "slow_share": float(np.mean([v[1] for v in vals]))}
               for k, vals in res.items()}
    for k, v in summary.items():
        print(f"{k:>10}: held-out PDMS {v['pdms']:.2f}  slow {100 * v['slow_share']:.0f} %")
    fold_seeds = [[sd for sd in seeds if fold_of[sd] == f] for f in folds]
    atomic_write_json(args.out / "gate_cv.json", {"folds": fold_seeds, "rounds": args.rounds, "seeds": args.seeds,
                                                  "consistency": args.consistency,
                                                  "summary": summary})


if __name__ == "__main__":
    main()
