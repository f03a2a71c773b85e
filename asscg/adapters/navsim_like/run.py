"""End-to-end: scenes -> branches -> gate -> evaluation rows into ``results.json`` (core schema)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asscg.core.actions import Binary
from asscg.core.io import atomic_write_json
from asscg.core.policies import LearnedGate
from asscg.core.report import aggregate, write_results
from asscg.core.runner import run_scene
from asscg.core.tasks import load_gate

from .adapter import (FixedBranch, NavsimAdapter, NavsimLikeBenchmark, Oracle, PlannerAdapter, RandomMatched,
                      consistency_of_gate)
from .gate import SceneSample, train_gate_rl, train_gate_sl
from .store import SceneStore, SplitSpec
from .train_branch import train_branch

ACTIONS = [a.name for a in Binary]


@dataclass(frozen=True)
class Preset:
    """Scene counts (seeds per type; up to 10 snapshots per rollout), training epochs, gate settings.

    ``val_t0_frames``: the snapshot frames of each navval rollout (the gate's training split). Snapshots of one
    rollout are 1 s apart and share their outcome, so the gate learns from the number of distinct rollouts far
    more than from the number of scenes: the full preset takes fewer snapshots of more rollouts.
    """

    train_seeds: int = 6
    val_seeds: int = 2
    test_seeds: int = 2
    fast_epochs: int = 30
    slow_epochs: int = 30
    gate_rounds: int = 1
    lambda_slow: float = 0.003  # 0.3 PDMS points per slow call; 0.01 (1 point) made GRPO drop the slow branch
    navhard_fraction: float = 0.33
    head: str = "mlp"
    val_t0_frames: tuple[int, ...] = SplitSpec.t0_frames
    consistency_cue: bool = False  # the gate also reads the fast plan's consistency (``NavsimAdapter``)


PRESETS = {"quick": Preset(), "full": Preset(20, 30, 6, 60, 40, 2, val_t0_frames=tuple(range(10, 101, 20)))}
BATCH_SIZE = 32


def splits(p: Preset) -> list[SplitSpec]:
    return [SplitSpec("navtest", 32000, p.test_seeds), SplitSpec("navtrain", 30000, p.train_seeds),
            SplitSpec("navval", 31000, p.val_seeds, p.val_t0_frames)]


def train_scenes(store: SceneStore, p: Preset, workers: int = 2) -> list:
    """navtrain of a preset (generated if missing): what ``asscg train-branch`` needs, nothing more."""
    spec = next(s for s in splits(p) if s.name == "navtrain")
    store.generate(spec, workers=workers)
    return list(store.load("navtrain").values())


def prepare_scenes(store: SceneStore, p: Preset, bench: NavsimLikeBenchmark, workers: int = 2) -> None:
    for spec in splits(p):
        store.generate(spec, workers=workers)
    if not store.manifest_path("navhard").is_file():
        scen = bench.scenes("navtest")
        scores = {sc.scene_id: bench.score(bench.load(sc), bench.reference(bench.load(sc))[1]).score for sc in scen}
        k = max(1, int(round(p.navhard_fraction * len(scores))))
        hard = sorted(scores, key=lambda s: (scores[s], s))[:k]
        store.write_subset("navhard", "navtest", hard, {"selection": "lowest PDM-Closed PDMS", "k": k})


def branch_scores(bench: NavsimLikeBenchmark, adapter: NavsimAdapter, split: str) -> list[SceneSample]:
    """Both branches on every scene of a split: gate samples, and the oracle's privileged view."""
    out = []
    for sc in bench.scenes(split):
        scene = bench.load(sc)
        fast, tokens, cues = adapter.run_fast(scene)
        slow = adapter.run_slow(scene)
        r = bench.score_many(scene, np.stack([fast, slow]))
        f, s = float(r[0].score[1]), float(r[1].score[1])
        bench.branch_scores[sc.scene_id] = (f, s)
        out.append(SceneSample(sc.scene_id, tokens.tokens, cues.vector, f, s))
    return out


def train_all(out: Path, p: Preset, store: SceneStore) -> NavsimLikeBenchmark:
    bench = NavsimLikeBenchmark(store)
    prepare_scenes(store, p, bench)
    train = list(store.load("navtrain").values())
    models = out / "models"
    train_branch("fast", train, models, epochs=p.fast_epochs, head=p.head, batch_size=BATCH_SIZE)
    train_branch("slow", train, models, epochs=p.slow_epochs, head=p.head, batch_size=BATCH_SIZE)
    adapter = NavsimAdapter(models, consistency=p.consistency_cue)
    samples = branch_scores(bench, adapter, "navval")
    sl = train_gate_sl(samples, models)
    train_gate_rl(samples, models, sl, lambda_slow=p.lambda_slow, rounds=p.gate_rounds)
    return bench


def evaluate(out: Path, split: str, store: SceneStore | None = None, models: Path | None = None,
             bench: NavsimLikeBenchmark | None = None) -> dict:
    """All rows on ``split``; writes ``out/results.json`` (navtest) or ``out/results_<split>.json``."""
    store = store or SceneStore()
    bench = bench or NavsimLikeBenchmark(store)
    models = models or out / "models"
    loaded = {row: load_gate(models / row, expected={"action_space": "binary"}) for row in ("gate_sl", "gate_rl")}
    cue_layouts = {consistency_of_gate(meta) for _, meta in loaded.values()}
    if len(cue_layouts) != 1:
        raise ValueError(f"navsim_like: gate_sl and gate_rl in {models} were trained on different cue layouts")
    adapter = NavsimAdapter(models, consistency=cue_layouts.pop())
    scen = bench.scenes(split)
    samples = branch_scores(bench, adapter, split)
    f = np.array([s.fast for s in samples])
    s = np.array([s.slow for s in samples])
    gates = {row: LearnedGate(model, row, force_query_on_empty=False) for row, (model, _) in loaded.items()}
    rows = []

    def run(policy, adp, privileged=False, learned=False, name=None):
        eps = [run_scene(bench, adp, policy, sc) for sc in scen]
        row = aggregate(name or policy.name, eps, ACTIONS, privileged=privileged, learned=learned)
        rows.append(row)
        return row

    results_gate = {}
    for row, gate in gates.items():
        results_gate[row] = run(gate, adapter, learned=True)
    order = ["fast", "slow", "random_matched", "oracle", "gate_sl", "gate_rl", "pdm_closed", "constant_velocity"]
    run(FixedBranch("fast", 0), adapter)
    run(FixedBranch("slow", 1), adapter)
    run(RandomMatched(results_gate["gate_rl"]["query_rate"]), adapter)
    run(Oracle(), adapter, privileged=True)
    for name in ("pdm_closed", "constant_velocity"):
        run(FixedBranch(name, 0), PlannerAdapter(name, bench), privileged=name == "pdm_closed")
    rows.sort(key=lambda r: order.index(r["policy"]))
    expert = [bench.score(bench.load(sc), bench.load(sc).expert_poses) for sc in scen]
    meta = {"n_scenes": len(scen), "space": "binary", "expert_log_pdms": float(np.mean([e.score for e in expert])),
            "expert_log_components": {k: float(np.mean([e.components[k] for e in expert])) for k in
                                      expert[0].components},
            "fast_beats_slow_share": float(np.mean(f > s)), "slow_beats_fast_share": float(np.mean(s > f)),
            "fast_pdms_branch": float(f.mean()), "slow_pdms_branch": float(s.mean())}
    path = out / ("results.json" if split == "navtest" else f"results_{split}.json")
    write_results(path, "navsim_like", split, rows, meta)
    return {"benchmark": "navsim_like", "split": split, "rows": rows, "meta": meta}


def demo(out: Path, preset: str = "quick") -> dict:
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    store = SceneStore()
    bench = train_all(out, PRESETS[preset], store)
    res = evaluate(out, "navtest", store, bench=bench)
    hard = evaluate(out, "navhard", store, bench=bench)
    atomic_write_json(out / "timing.json", {"demo_wall_s": time.perf_counter() - t0, "preset": preset})
    return {"navtest": res, "navhard": hard}
