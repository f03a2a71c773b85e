"""Aggregation of episodes into result rows, ``results.json``, terminal tables and score-vs-compute plots.

A row (one policy on one split) has the fields ``policy, score, components, query_rate, avg_query_interval,
action_ratio, latency_ms_per_frame, per_type, n_scenes`` plus ``score_std`` and ``seeds`` for rows averaged
over training seeds, ``gate_ms_per_frame``, ``slow_calls_per_scene``, ``n_failed`` and ``failures``.
Timing fields (``*_ms_*``) are measured wall-clock times and differ between runs; every other field is a pure
function of the seeds.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .io import atomic_write_json
from .records import EpisodeRecord

TIMING_FIELDS = ("latency_ms_per_frame", "gate_ms_per_frame", "slow_ms_per_call")


def _mean(values: Iterable[float]) -> float:
    values = list(values)
    return float(np.mean(values)) if values else float("nan")


def aggregate(policy: str, episodes: Sequence[EpisodeRecord], action_names: Sequence[str], costly: int,
              *, privileged: bool = False, learned: bool = False) -> dict[str, Any]:
    """One result row from the episodes of one policy (possibly several seeds, grouped by ``ep.seed``).

    ``costly``: the action space's costly action id (its rate is ``query_rate``)."""
    if not episodes:
        raise ValueError(f"no episodes for policy {policy!r}")
    by_seed: dict[int, list[EpisodeRecord]] = defaultdict(list)
    for ep in episodes:
        by_seed[ep.meta.get("train_seed", ep.seed)].append(ep)
    seed_scores = [_mean(e.score for e in eps) for _, eps in sorted(by_seed.items())]
    frames = [f for ep in episodes for f in ep.frames]
    actions = np.array([f.action for f in frames if f.action >= 0], dtype=int)
    counts = np.bincount(actions, minlength=len(action_names)) if actions.size else np.zeros(len(action_names))
    n_frames = max(int(counts.sum()), 1)
    n_slow = int(counts[costly])
    comps: dict[str, list[float]] = defaultdict(list)
    for ep in episodes:
        for k, v in ep.result.components.items():
            comps[k].append(float(v))
    per_type: dict[str, list[float]] = defaultdict(list)
    for ep in episodes:
        per_type[ep.scenario_type].append(ep.score)
    slow_times = [f.slow_s for f in frames if f.slow_s > 0]
    row = {
        "policy": policy,
        "score": _mean(seed_scores),
        "score_std": float(np.std(seed_scores)) if len(seed_scores) > 1 else 0.0,
        "seeds": sorted(by_seed),
        "components": {k: _mean(v) for k, v in sorted(comps.items())},
        "query_rate": n_slow / n_frames,
        "avg_query_interval": (n_frames / n_slow) if n_slow else None,
        "action_ratio": {name: float(counts[i]) / n_frames for i, name in enumerate(action_names)},
        "latency_ms_per_frame": 1000.0 * _mean(f.frame_s for f in frames),
        "gate_ms_per_frame": 1000.0 * _mean(f.gate_s for f in frames),
        "slow_ms_per_call": 1000.0 * _mean(slow_times) if slow_times else 0.0,
        "slow_calls_per_scene": n_slow / max(len(episodes), 1),
        "per_type": {k: _mean(v) for k, v in sorted(per_type.items())},
        "n_scenes": len({ep.scene_id for ep in episodes}),
        "n_failed": sum(ep.failed for ep in episodes),
        "failures": [{"scene_id": ep.scene_id, "reason": ep.result.reason} for ep in episodes if ep.failed][:20],
        "privileged": privileged,
        "learned": learned,
    }
    return row


def write_results(path: str | Path, benchmark: str, split: str, rows: Sequence[Mapping[str, Any]],
                  meta: Mapping[str, Any] | None = None) -> Path:
    path = Path(path)
    atomic_write_json(path, {"benchmark": benchmark, "split": split, "rows": list(rows), "meta": dict(meta or {})})
    return path


def strip_timing(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row without its measured wall-clock fields (for determinism comparisons)."""
    return {k: v for k, v in row.items() if k not in TIMING_FIELDS}


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "nan" if np.isnan(v) else f"{v:.{digits}f}"
    return str(v)


def results_table(results: Mapping[str, Any]):
    """A ``rich`` table of a results dict: score, components, slow usage and latency, one row per policy."""
    from rich.table import Table

    rows = results["rows"]
    comp_names = sorted({k for r in rows for k in r["components"]})
    table = Table(title=f"{results['benchmark']} / {results['split']}")
    for col in ["policy", "score", *comp_names, "query %", "interval", "ms/frame"]:
        table.add_column(col, justify="left" if col == "policy" else "right", overflow="fold")
    for r in rows:
        score = _fmt(r["score"]) + (f" ± {r['score_std']:.2f}" if r.get("score_std") else "")
        name = r["policy"] + (" *" if r.get("privileged") else "")
        table.add_row(name, score, *[_fmt(r["components"].get(c), 3) for c in comp_names],
                      _fmt(100 * r["query_rate"], 1), _fmt(r["avg_query_interval"]), _fmt(r["latency_ms_per_frame"]))
    table.caption = "* privileged (upper bound)"
    return table


def per_type_table(results: Mapping[str, Any]):
    """Scenario types as rows, policies as columns (the shape of the paper's per-type tables)."""
    from rich.table import Table

    rows = results["rows"]
    types = sorted({k for r in rows for k in r["per_type"]})
    table = Table(title=f"{results['benchmark']} / {results['split']}: score per scenario type")
    table.add_column("type")
    for r in rows:
        table.add_column(r["policy"], justify="right", overflow="fold")
    for t in types:
        table.add_row(t, *[_fmt(r["per_type"].get(t), 1) for r in rows])
    return table


def print_results(results: Mapping[str, Any], *, per_type: bool = False) -> None:
    from rich.console import Console

    console = Console(width=max(160, 12 * len(results["rows"]) + 40))
    console.print(results_table(results))
    if per_type:
        console.print(per_type_table(results))


def markdown_table(results: Mapping[str, Any]) -> str:
    rows = results["rows"]
    comp_names = sorted({k for r in rows for k in r["components"]})
    head = ["policy", "score", *comp_names, "query %", "avg interval", "ms/frame"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        score = _fmt(r["score"]) + (f" ± {r['score_std']:.2f}" if r.get("score_std") else "")
        cells = [r["policy"] + (" (privileged)" if r.get("privileged") else ""), score,
                 *[_fmt(r["components"].get(c), 3) for c in comp_names], _fmt(100 * r["query_rate"], 1),
                 _fmt(r["avg_query_interval"]), _fmt(r["latency_ms_per_frame"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_score_vs_compute(results: Mapping[str, Any], path: str | Path) -> Path:
    """Score against slow usage (query rate) for every row, learned rows highlighted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for r in results["rows"]:
        x, y = 100 * r["query_rate"], r["score"]
        style = {"marker": "*", "s": 140, "color": "tab:red"} if r.get("learned") else (
            {"marker": "^", "s": 60, "color": "tab:gray"} if r.get("privileged") else
            {"marker": "o", "s": 40, "color": "tab:blue"})
        ax.scatter([x], [y], **style, zorder=3)
        if r.get("score_std"):
            ax.errorbar([x], [y], yerr=[r["score_std"]], color=style["color"], capsize=3, zorder=2)
        ax.annotate(r["policy"], (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set_xlabel("slow usage [% of frames]")
    ax.set_ylabel("score")
    ax.set_title(f"{results['benchmark']} / {results['split']}: score vs compute")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
