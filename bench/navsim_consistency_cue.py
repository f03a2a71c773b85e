"""How well the fast branch's plan-consistency cue (``NavsimAdapter.plan_consistency``) flags scenes where the fast
branch loses to the slow one, on navval (the gate's split; navtest is never read).

Scores both branches on every ``--every``-th navval scene and prints AUCs of the cue for "fast below slow" and
"fast below slow by more than --big points", its correlation with slow - fast, and slow - fast above / below
quantiles of the cue.

    ASSCG_NAVSIM_SCENES=... .venv/bin/python bench/navsim_consistency_cue.py --branches RUN/branches --every 2
"""

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.stats import rankdata

from asscg.adapters.navsim_like.adapter import NavsimAdapter, NavsimLikeBenchmark
from asscg.adapters.navsim_like.store import SceneStore


def auc(score: np.ndarray, positive: np.ndarray) -> float:
    """Probability that a positive scene has a larger ``score`` than a negative one (ties count half)."""
    r = rankdata(score)
    n1 = int(positive.sum())
    return float((r[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * (len(score) - n1)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--branches", type=Path, required=True, help="a run's trained branches (RUN/branches)")
    ap.add_argument("--every", type=int, default=1, help="score every k-th navval scene (store order)")
    ap.add_argument("--big", type=float, default=10.0, help="a large fast failure: fast below slow by this [PDMS]")
    args = ap.parse_args()
    torch.set_num_threads(1)
    bench = NavsimLikeBenchmark(SceneStore())
    adapter = NavsimAdapter(args.branches)  # the cue is computed here once, not also inside run_fast
    cue, fast, slow = [], [], []
    for sc in bench.scenes("navval")[:: args.every]:
        scene = bench.load(sc)
        f_poses, _, _ = adapter.run_fast(scene)
        cue.append(adapter.plan_consistency(scene, f_poses))
        r = bench.score_many(scene, np.stack([f_poses, adapter.run_slow(scene)]))
        fast.append(float(r[0].score[1]))
        slow.append(float(r[1].score[1]))
    cue, fast, slow = map(np.array, (cue, fast, slow))
    gain = slow - fast
    print(f"scenes {len(cue)}; cue median {np.median(cue):.2f} m")
    print(f"AUC fast < slow: {auc(cue, gain > 0):.3f}; fast < slow - {args.big:g}: {auc(cue, gain > args.big):.3f} "
          f"({int((gain > args.big).sum())} scenes); corr(cue, slow - fast) {np.corrcoef(cue, gain)[0, 1]:.3f}")
    for q in (0.5, 0.8, 0.9):
        t = np.quantile(cue, q)
        k = cue > t
        print(f"cue > {t:.2f} m (top {100 * (1 - q):.0f} %): slow - fast {gain[k].mean():+.2f}, "
              f"rest {gain[~k].mean():+.2f}")


if __name__ == "__main__":
    main()
