"""navsim_like gate settings by cross-validation over the navval rollout seeds (navtest is never read).

The core pipeline's pieces on a run folder of their own: the suite's prepare stage (scenes; branches reused from
``--branches``), ``collect_schedules`` (every navval scene under ``always`` = slow and ``never`` = fast, logged
and resumable), then for each fold and training seed ``train_sft`` on the best schedule of the fold's training
scenes and, at every lambda_call, rounds of ``collect_behaviour`` on those scenes + ``train_rl`` (the preset's
settings otherwise). The rollout seeds are dealt round-robin into ``--folds`` folds (default: one fold per seed), so
the snapshots of one rollout never sit on both sides. A held-out scene scores the branch the greedy gate picks
(the branches are deterministic: the schedule episodes hold both scores). Prints held-out PDMS and slow usage per
setting, and the winner AUC: how well the gate's p(SLOW) ranks the held-out scenes where one branch beats the
other by >= 1 PDMS (mean over folds and seeds); writes OUT/gate_cv.json.

    .venv/bin/python bench/navsim_gate_cv.py --branches RUN/branches --out runs/navsim_gate_cv --lambdas 0,0.003,0.01
"""

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from asscg.core.config import load_config
from asscg.core.gate_io import GateBatch
from asscg.core.io import atomic_write_json
from asscg.core.gate import GateNetwork
from asscg.core.pipeline import PipelineConfig, Run, collect_behaviour, collect_schedules
from asscg.core.tasks import load_gate, save_gate
from asscg.core.train.rl import train_rl
from asscg.core.train.sft import best_schedule_labels, train_sft


def auc(scores: np.ndarray, positive: np.ndarray) -> float | None:
    """Area under the ROC curve of ``scores`` for the ``positive`` labels (Mann-Whitney, ties count half);
    None without both classes."""
    pos, neg = scores[positive], scores[~positive]
    if not len(pos) or not len(neg):
        return None
    greater = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    return float(greater / (len(pos) * len(neg)))


def p_slow(model, episodes) -> np.ndarray:
    """The greedy gate's p(SLOW) on single-frame episodes (features do not depend on the logged action)."""
    with torch.no_grad():
        logits, _ = model.eval()(GateBatch.from_episodes(episodes))
    return torch.softmax(logits[:, 0], -1)[:, 1].numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--branches", type=Path, required=True, help="a run's trained branches (RUN/branches)")
    ap.add_argument("--out", type=Path, default=Path("runs/navsim_gate_cv"))
    ap.add_argument("--config", type=Path, default=Path("configs/navsim_like/quick.yaml"))
    ap.add_argument("--lambdas", default="0,0.003,0.01")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--folds", type=int, default=0, help="number of folds (0: one per navval rollout seed)")
    ap.add_argument("--consistency", action="store_true", help="gate cues include the fast plan's consistency")
    ap.add_argument("overrides", nargs="*", help="key=value config overrides")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config(PipelineConfig, args.config, [
        f"benchmark.options.branches_dir={args.branches}", f"benchmark.options.consistency_cue={args.consistency}",
        *args.overrides])
    run = Run(cfg, args.out)
    try:
        schedules = collect_schedules(run)
        space = run.space
        by_scene = {}
        for e in schedules:
            by_scene.setdefault(e.scene_id, {})[int(e.action[0])] = e
        scene_ids = sorted(by_scene)
        fast = {s: by_scene[s][space.null].score for s in scene_ids}
        slow = {s: by_scene[s][space.costly].score for s in scene_ids}
        scenarios = {sc.scene_id: sc for sc in run.scenarios(cfg.collect.split or run.suite.splits.train, None)}
        seed_of = lambda s: s.split("/")[1]  # noqa: E731  (scene ids are TYPE/SEED/T0)
        seeds = sorted({seed_of(s) for s in scene_ids}, key=int)
        n_folds = args.folds or len(seeds)
        if not 2 <= n_folds <= len(seeds):
            ap.error(f"--folds must be between 2 and the {len(seeds)} navval seeds, got {n_folds}")
        fold_of = {sd: i % n_folds for i, sd in enumerate(seeds)}
        lambdas = [float(x) for x in args.lambdas.split(",")]
        res: dict[str, list] = {"fast": [], "slow": [], "sl": [], **{f"rl_{lam:g}": [] for lam in lambdas}}

        def scored(test: list[str], pick_slow: np.ndarray) -> tuple[float, float]:
            return float(np.mean([slow[s] if x else fast[s] for s, x in zip(test, pick_slow)])), float(np.mean(pick_slow))

        aucs: dict[str, list] = {}

        def winner_auc(key: str, test: list[str], p: np.ndarray) -> None:
            """How well the gate's p(SLOW) ranks the held-out scenes where one branch wins by >= 1 PDMS."""
            d = np.array([slow[s] - fast[s] for s in test])
            decided = np.abs(d) >= 1.0
            aucs.setdefault(key, []).append(auc(p[decided], d[decided] > 0))

        cv = run.models_dir / "cv"
        for held in range(n_folds):
            train = [s for s in scene_ids if fold_of[seed_of(s)] != held]
            test = [s for s in scene_ids if fold_of[seed_of(s)] == held]
            test_eps = [by_scene[s][space.null] for s in test]
            res["fast"].append(scored(test, np.zeros(len(test), bool)))
            res["slow"].append(scored(test, np.ones(len(test), bool)))
            labels = best_schedule_labels([e for s in train for e in by_scene[s].values()], space.costly)
            for seed in range(args.seeds):
                sl_stem = cv / f"f{held}_sft_seed{seed}"
                if not sl_stem.with_suffix(".json").exists():
                    torch.manual_seed(seed)  # as the pipeline's SFT stage builds its gate
                    a = run.adapter
                    model = GateNetwork(cfg.gate, a.token_dim, a.guidance_dim, a.cue_dim, space.n)
                    train_sft(model, labels, dataclasses.replace(cfg.sft, seed=seed))
                    save_gate(sl_stem, model, space, {"row": "sft", "seed": seed, "fold": held})
                reference, _ = load_gate(sl_stem)
                p_sl = p_slow(reference, test_eps)
                res["sl"].append(scored(test, p_sl > 0.5))
                winner_auc("sl", test, p_sl)
                for lam in lambdas:
                    tag = f"cv_f{held}_l{lam:g}"
                    current = sl_stem
                    for r in range(args.rounds):
                        stem = cv / f"{tag}_seed{seed}_round{r}"
                        if not stem.with_suffix(".json").exists():
                            episodes = collect_behaviour(run, current, tag, seed, r, [scenarios[s] for s in train])
                            model, _ = load_gate(current)
                            model.train()
                            rl = dataclasses.replace(cfg.rl, lambda_call=lam, seed=seed * 100 + r)
                            train_rl(model, reference, episodes, rl, cost_action=space.costly)
                            save_gate(stem, model, space, {"row": "sft_grpo", "seed": seed, "fold": held,
                                                           "rl": dataclasses.asdict(rl)})
                        current = stem
                    model, _ = load_gate(current)
                    p_rl = p_slow(model, test_eps)
                    res[f"rl_{lam:g}"].append(scored(test, p_rl > 0.5))
                    winner_auc(f"rl_{lam:g}", test, p_rl)
    finally:
        run.close()
    summary = {k: {"pdms": float(np.mean([v[0] for v in vals])), "slow_share": float(np.mean([v[1] for v in vals]))}
               for k, vals in res.items()}
    for k, vals in aucs.items():
        found = [a for a in vals if a is not None]
        summary[k]["winner_auc"] = float(np.mean(found)) if found else None
    for k, v in summary.items():
        tail = f"  winner AUC {v['winner_auc']:.3f}" if v.get("winner_auc") is not None else ""
        print(f"{k:>10}: held-out PDMS {v['pdms']:.2f}  slow {100 * v['slow_share']:.0f} %{tail}")
    fold_seeds = [[sd for sd in seeds if fold_of[sd] == f] for f in range(n_folds)]
    atomic_write_json(args.out / "gate_cv.json", {"folds": fold_seeds, "rounds": args.rounds, "seeds": args.seeds,
                                                  "consistency": args.consistency, "lambdas": lambdas,
                                                  "summary": summary})


if __name__ == "__main__":
    main()
