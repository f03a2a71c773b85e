"""Aggregation of episodes into result rows, ``results.json``, terminal tables and score-vs-compute plots.

A row (one policy on one split) has the fields ``policy, score, components, query_rate, avg_query_interval,
action_ratio, latency_ms_per_frame, per_type, n_scenes`` plus ``score_std`` and ``seeds`` for rows averaged
over training seeds, ``gate_ms_per_frame``, ``slow_calls_per_scene``, ``n_failed`` and ``failures``;
``per_type_action_ratio`` (each scenario type's share of frames per action) and ``episode_share_with_action``
(the share of episodes that apply an action at least once, e.g. how many episodes DROP at all);
``guidance_lag_frames`` (how many frames after its query the guidance landed, mean over landed calls: 0 when
synchronous) and ``slow_compute_ms_per_call`` (what the slow planner spent per landed call, wherever it ran).
Timing fields (``*_ms_*``) are measured wall-clock times and differ between runs; every other field is a pure
function of the seeds. Learned rows also carry ``collapsed``: the action the gate applies on at least 99 % of the
frames (``flag_collapse``, which also logs a warning), else None.

Tables mark the best non-privileged row and the privileged ones and flag collapsed learned rows; the plot draws the
Pareto front of the fixed schedules (``pareto_front``, ``fixed_front_rows``) under the other rows.
"""

from __future__ import annotations

import logging
import re
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .io import atomic_write_json
from .records import EpisodeRecord

log = logging.getLogger("asscg")

TIMING_FIELDS = ("latency_ms_per_frame", "gate_ms_per_frame", "slow_ms_per_call", "slow_compute_ms_per_call")


def _mean(values: Iterable[float]) -> float:
    values = list(values)
    return float(np.mean(values)) if values else float("nan")


def _action_counts(episodes: Sequence[EpisodeRecord], n_actions: int) -> np.ndarray:
    """[A] how often each action was applied over the decided frames (action >= 0)."""
    actions = np.array([f.action for ep in episodes for f in ep.frames if f.action >= 0], dtype=int)
    return np.bincount(actions, minlength=n_actions) if actions.size else np.zeros(n_actions, dtype=int)


def _ratio(counts: np.ndarray, action_names: Sequence[str]) -> dict[str, float]:
    n = max(int(counts.sum()), 1)
    return {name: float(counts[i]) / n for i, name in enumerate(action_names)}


def _landed_calls(episodes: Sequence[EpisodeRecord]) -> tuple[list[int], list[float]]:
    """Per landed slow call: frames from its query to its landing, and its compute time [s]."""
    landed = [f for ep in episodes for f in ep.frames if f.guidance_lag >= 0]
    return [f.guidance_lag for f in landed], [f.slow_compute_s for f in landed]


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
    # per seed as well as pooled: a mean with a large std says little until one sees which seed fell, and one
    # seed that collapsed to always-Query and one that never queries pool into a plausible-looking ratio
    seed_ratios = [_ratio(_action_counts(eps, len(action_names)), action_names) for _, eps in sorted(by_seed.items())]
    frames = [f for ep in episodes for f in ep.frames]
    counts = _action_counts(episodes, len(action_names))
    n_frames = max(int(counts.sum()), 1)
    n_slow = int(counts[costly])
    comps: dict[str, list[float]] = defaultdict(list)
    for ep in episodes:
        for k, v in ep.result.components.items():
            comps[k].append(float(v))
    per_type: dict[str, list[float]] = defaultdict(list)
    type_episodes: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for ep in episodes:
        per_type[ep.scenario_type].append(ep.score)
        type_episodes[ep.scenario_type].append(ep)
    used = [_action_counts([ep], len(action_names)) > 0 for ep in episodes]
    lags, computes = _landed_calls(episodes)
    slow_times = [f.slow_s for f in frames if f.slow_s > 0]
    row = {
        "policy": policy,
        "score": _mean(seed_scores),
        "score_std": float(np.std(seed_scores)) if len(seed_scores) > 1 else 0.0,
        "seeds": sorted(by_seed),
        "seed_scores": seed_scores,
        "seed_query_rates": [r[action_names[costly]] for r in seed_ratios],
        "seed_action_ratios": seed_ratios,
        "components": {k: _mean(v) for k, v in sorted(comps.items())},
        "query_rate": n_slow / n_frames,
        "avg_query_interval": (n_frames / n_slow) if n_slow else None,
        "action_ratio": _ratio(counts, action_names),
        "latency_ms_per_frame": 1000.0 * _mean(f.frame_s for f in frames),
        "gate_ms_per_frame": 1000.0 * _mean(f.gate_s for f in frames),
        "slow_ms_per_call": 1000.0 * _mean(slow_times) if slow_times else 0.0,
        "slow_calls_per_scene": n_slow / max(len(episodes), 1),
        "per_type": {k: _mean(v) for k, v in sorted(per_type.items())},
        "per_type_action_ratio": {k: _ratio(_action_counts(v, len(action_names)), action_names)
                                  for k, v in sorted(type_episodes.items())},
        "episode_share_with_action": {name: float(np.mean([u[i] for u in used]))
                                      for i, name in enumerate(action_names)},
        "guidance_lag_frames": _mean(lags) if lags else None,
        "slow_compute_ms_per_call": 1000.0 * _mean(computes) if computes else None,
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


#: A fixed query schedule row: the candidates of the fixed-stride Pareto front (``always`` is ``every_1``).
_FIXED_SCHEDULE = re.compile(r"^(always|never|every_\d+)$")
#: A learned row whose greedy gate applies one action on at least this share of frames has collapsed.
COLLAPSE_SHARE = 0.99


def _base_name(policy: str) -> str:
    """A row name without the ``tag:`` prefix ``asscg compare`` adds."""
    return policy.rsplit(":", 1)[-1]


def is_fixed_schedule(policy: str) -> bool:
    """``always``, ``never`` or ``every_K`` (also behind a ``compare`` tag such as ``run_a:every_3``)."""
    return bool(_FIXED_SCHEDULE.match(_base_name(policy)))


def pareto_front(points: Iterable[tuple[float, float]]) -> list[tuple[float, float]]:
    """The upper-left envelope of ``(cost, score)`` points: those no other point beats on both axes.

    A point is on the front when every point with lower or equal cost scores strictly less (for equal points only
    one is kept). Non-finite points are ignored.

    Returns:
        The front sorted by cost ascending; its scores then strictly increase.
    """
    pts = sorted({(float(x), float(y)) for x, y in points if np.isfinite(x) and np.isfinite(y)},
                 key=lambda p: (p[0], -p[1]))
    front: list[tuple[float, float]] = []
    for x, y in pts:
        if not front or y > front[-1][1]:
            front.append((x, y))
    return front


def fixed_front_rows(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The fixed-schedule rows on the Pareto front of (query rate, score), by query rate ascending."""
    fixed = [r for r in rows if is_fixed_schedule(r["policy"]) and not r.get("privileged")]
    front = set(pareto_front((r["query_rate"], r["score"]) for r in fixed))
    on = [r for r in fixed if (float(r["query_rate"]), float(r["score"])) in front]
    seen, out = set(), []
    for r in sorted(on, key=lambda r: (r["query_rate"], r["policy"])):
        if (r["query_rate"], r["score"]) not in seen:
            seen.add((r["query_rate"], r["score"]))
            out.append(r)
    return out


def collapsed_action(row: Mapping[str, Any], share: float = COLLAPSE_SHARE) -> tuple[str, float] | None:
    """``(action, share of frames)`` when one action takes at least ``share`` of the row's frames, else None.

    Meant for learned rows: a gate that (nearly) always Queries, Caches or Drops has collapsed to a fixed
    schedule (a known failure of offline PPO); fixed rows such as ``always`` do so by design."""
    ratios = row.get("action_ratio") or {}
    if not ratios:
        return None
    name, value = max(ratios.items(), key=lambda kv: kv[1])
    return (name, float(value)) if value >= share else None


def collapsed_seeds(row: Mapping[str, Any], share: float = COLLAPSE_SHARE) -> dict[int, tuple[str, float]]:
    """Training seed -> ``(action, share of frames)`` for each seed of a row whose gate applies one action on at
    least ``share`` of its frames (from ``seed_action_ratios``; empty for rows without them)."""
    hits = {}
    for seed, ratios in zip(row.get("seeds") or [], row.get("seed_action_ratios") or []):
        hit = collapsed_action({"action_ratio": ratios}, share)
        if hit is not None:
            hits[int(seed)] = hit
    return hits


def flag_collapse(row: dict[str, Any], split: str = "") -> str | None:
    """Record in ``row["collapsed"]`` the action a learned row collapsed to (None when it did not) and in
    ``row["collapsed_seeds"]`` the action of each training seed that did (a row can look fine pooled while one
    seed never queries and another always does); log a warning naming each; returns ``row["collapsed"]``."""
    where = f" on {split}" if split else ""
    hit = collapsed_action(row)
    row["collapsed"] = None if hit is None else hit[0]
    seeds = collapsed_seeds(row)
    row["collapsed_seeds"] = {str(seed): action for seed, (action, _) in seeds.items()}
    if hit is not None:
        log.warning("%s%s has collapsed to one action: %s on %.1f %% of frames, a fixed schedule rather than a "
                    "gate (offline RL can do this, PPO especially)", row["policy"], where, hit[0], 100 * hit[1])
    elif seeds:
        log.warning("%s%s: %s collapsed to one action (offline RL can do this, PPO especially); the row's mean "
                    "averages fixed schedules with gates", row["policy"], where, _seed_collapse_text(seeds))
    return row["collapsed"]


def _seed_collapse_text(seeds: Mapping[int, tuple[str, float]]) -> str:
    return ", ".join(f"seed {s} {100 * v:.0f} % {a}" for s, (a, v) in sorted(seeds.items()))


def best_row(rows: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The non-privileged row with the highest score (privileged rows are upper bounds, not contenders)."""
    fair = [r for r in rows if not r.get("privileged") and np.isfinite(r["score"])]
    return max(fair, key=lambda r: r["score"]) if fair else None


def row_notes(results: Mapping[str, Any]) -> dict[str, str]:
    """A short note per row name: ``best``, ``privileged``, ``COLLAPSED: 100 % QUERY`` (learned rows only)."""
    rows = results["rows"]
    best = best_row(rows)
    notes: dict[str, str] = {}
    for r in rows:
        parts = []
        if best is not None and r["policy"] == best["policy"]:
            parts.append("best")
        if r.get("privileged"):
            parts.append("privileged")
        hit = collapsed_action(r) if r.get("learned") else None
        seeds = collapsed_seeds(r) if r.get("learned") and hit is None else {}
        if hit is not None:
            parts.append(f"COLLAPSED: {100 * hit[1]:.0f} % {hit[0]}")
        elif seeds:
            parts.append(f"COLLAPSED: {_seed_collapse_text(seeds)}")
        notes[r["policy"]] = ", ".join(parts)
    return notes


#: The width ``print_results`` lays tables out for (a terminal of 100 columns, issue 18).
TABLE_WIDTH = 100


def abbreviations(names: Sequence[str], keep: int = 6) -> dict[str, str]:
    """A short, unique header per name: names of at most ``keep`` characters stay, longer ones become the
    initials of their words (``background_collisions`` -> ``BC``, ``time_to_collision_within_bound`` -> ``TTCWB``);
    names that share initials keep more letters of their first word (``stale_rate`` / ``switch_rate`` -> ``StR`` /
    ``SwR``), and a digit is appended only if that is not enough."""
    out: dict[str, str] = {n: n for n in names if len(n) <= keep}
    long = [n for n in names if n not in out]
    words = {n: [w for w in re.split(r"[^0-9A-Za-z]+", n) if w] or [n] for n in long}

    def short(n: str, k: int) -> str:
        first, rest = words[n][0], words[n][1:]
        return first[:k].capitalize() + "".join(w[0] for w in rest).upper()

    groups: dict[str, list[str]] = {}
    for n in long:
        groups.setdefault(short(n, 1), []).append(n)
    used = set(out.values())
    for base, group in groups.items():
        k = 1
        while len(group) > 1 and len({short(n, k) for n in group}) < len(group) and \
                k < max(len(words[n][0]) for n in group):
            k += 1
        for n in group:
            cand, i = short(n, k), 2
            while cand in used:
                cand, i = f"{short(n, k)}{i}", i + 1
            out[n] = cand
            used.add(cand)
    return {n: out[n] for n in names}


def _wrap_words(name: str, width: int) -> list[str]:
    """``name``'s words (split at ``_``) packed into lines of at most ``width`` characters where they fit, each
    line but the last ending in the ``_`` it was split at; a word is never broken."""
    words = name.split("_")
    lines = [words[0]]
    for w in words[1:]:
        if len(lines[-1]) + 1 + len(w) <= width:
            lines[-1] += "_" + w
        else:
            lines[-1] += "_"
            lines.append(w)
    return lines


def _table_width(widths: Sequence[int]) -> int:
    """Rendered width of a rich table (heavy-head box, padding 1) whose columns hold ``widths`` characters."""
    return 1 + sum(w + 3 for w in widths)


def _results_cells(results: Mapping[str, Any]):
    rows = results["rows"]
    comp_names = sorted({k for r in rows for k in r["components"]})
    notes = row_notes(results)
    body = []
    for r in rows:
        score = _fmt(r["score"]) + (f" ± {r['score_std']:.2f}" if r.get("score_std") else "")
        note = notes[r["policy"]]
        style = "bold" if note.startswith("best") else ("red" if "COLLAPSED" in note else None)
        cells = {"policy": r["policy"] + (" *" if r.get("privileged") else ""), "score": score,
                 **{f"c:{c}": _fmt(r["components"].get(c), 3) for c in comp_names},
                 "query %": _fmt(100 * r["query_rate"], 1), "interval": _fmt(r["avg_query_interval"]),
                 "ms/frame": _fmt(r["latency_ms_per_frame"]), "note": note}
        body.append((cells, style))
    return comp_names, body


def results_tables(results: Mapping[str, Any], width: int = TABLE_WIDTH) -> tuple[list, list[str], dict[str, str]]:
    """The results as ``(title, rich table)`` pairs that fit ``width`` columns, the lines to print under them and
    the key of the abbreviated headers (abbreviation -> component).

    One table of score, components, slow usage and latency, one row per policy, when it fits. Otherwise the
    component headers are wrapped at the ``_`` between words if that makes it fit, else those longer than their
    values are abbreviated (``abbreviations``; the key is printed under the
    tables), and if the table is still too wide the components that do not fit go to continuation tables that
    repeat the policy column; the note column wraps at spaces as a last resort. The best non-privileged row is
    bold, privileged rows carry ``*``, a learned row that collapsed to one action is flagged in the note column;
    the lines under the tables explain the marks, give the key and ``meta.note`` (e.g. what the full preset
    reaches)."""
    from rich.markup import escape
    from rich.table import Table

    comp_names, body = _results_cells(results)
    fixed_head = ["policy", "score"]
    fixed_tail = ["query %", "interval", "ms/frame", "note"]
    comp_keys = [f"c:{c}" for c in comp_names]

    def natural(key: str, header: str) -> int:
        return max([len(line) for line in header.split("\n")] + [len(cells[key]) for cells, _ in body])

    def min_note() -> int:  # the note column may wrap at spaces
        return max([len("note")] + [len(w) for cells, _ in body for w in cells["note"].split()])

    headers = {k: k for k in fixed_head + fixed_tail} | {f"c:{c}": c for c in comp_names}
    key: dict[str, str] = {}

    def fits(keys: Sequence[str], note_min: bool = False) -> bool:
        widths = [min_note() if (k == "note" and note_min) else natural(k, headers[k]) for k in keys]
        return _table_width(widths) <= width

    all_keys = fixed_head + comp_keys + fixed_tail
    if not fits(all_keys, note_min=True):  # first try headers wrapped at the "_" between words ("stale_" over "rate")
        value_w = {f"c:{c}": max(len(cells[f"c:{c}"]) for cells, _ in body) for c in comp_names}
        wrapped = {k: "\n".join(_wrap_words(headers[k], value_w[k])) for k in comp_keys}
        widths = [min_note() if k == "note" else natural(k, wrapped.get(k, headers[k])) for k in all_keys]
        if _table_width(widths) <= width:
            headers.update(wrapped)
    if not fits(all_keys, note_min=True):
        short = abbreviations(comp_names)
        for c in comp_names:
            if short[c] != c and len(c) > max(len(cells[f"c:{c}"]) for cells, _ in body):
                headers[f"c:{c}"] = short[c]
                key[short[c]] = c
    groups: list[list[str]] = []
    first = list(fixed_head)
    rest = list(comp_keys)
    while rest and fits(first + [rest[0]] + fixed_tail, note_min=True):
        first.append(rest.pop(0))
    groups.append(first + fixed_tail)
    while rest:
        group = ["policy", rest.pop(0)]
        while rest and fits(group + [rest[0]]):
            group.append(rest.pop(0))
        groups.append(group)
    tables = []
    title = f"{results['benchmark']} / {results['split']}"
    for i, keys in enumerate(groups):
        widths = {k: natural(k, headers[k]) for k in keys}
        if "note" in widths and _table_width(list(widths.values())) > width:
            widths["note"] = max(min_note(), width - _table_width([w for k, w in widths.items() if k != "note"]) - 3)
        table = Table()
        for k in keys:
            table.add_column(escape(headers[k]), justify="left" if k in ("policy", "note") else "right",
                             width=widths[k], no_wrap=k != "note", overflow="fold")
        for cells, style in body:
            table.add_row(*[escape(cells[k]) for k in keys], style=style)
        tables.append((title if i == 0 else f"{title} (continued)", table))
    lines = ["* privileged (upper bound); best: the highest non-privileged score"]
    if key:
        lines.append("key: " + ", ".join(f"{a} = {n}" for a, n in key.items()))
    if (results.get("meta") or {}).get("note"):
        lines.append(results["meta"]["note"])
    return tables, lines, key


def results_table(results: Mapping[str, Any]):
    """The results as one ``rich`` table at any width, the marks' legend and ``meta.note`` in its caption
    (``print_results`` lays them out for a terminal instead: ``results_tables``)."""
    from rich.markup import escape

    tables, lines, _ = results_tables(results, width=10**6)
    title, table = tables[0]
    table.title = escape(title)
    table.caption = escape("\n".join(lines))  # plain text: "[grpo]" is no markup tag
    table.caption_justify = "left"
    return table


def per_type_tables(results: Mapping[str, Any], width: int = TABLE_WIDTH) -> list:
    """Scenario types as rows, policies as columns (the shape of the paper's per-type tables), as ``(title, rich
    table)`` pairs: as many tables as ``width`` needs, each repeating the type column."""
    from rich.markup import escape
    from rich.table import Table

    rows = results["rows"]
    types = sorted({k for r in rows for k in r["per_type"]})
    cells = [[_fmt(r["per_type"].get(t), 1) for t in types] for r in rows]
    type_w = max([len("type")] + [len(t) for t in types])
    most = max(5, width - _table_width([type_w]) - 3)  # a policy name wraps only when one column cannot hold it
    col_w = [min(most, max([len(r["policy"])] + [len(c) for c in col])) for r, col in zip(rows, cells)]
    groups: list[list[int]] = []
    for i in range(len(rows)):
        if groups and _table_width([type_w] + [col_w[j] for j in groups[-1]] + [col_w[i]]) <= width:
            groups[-1].append(i)
        else:
            groups.append([i])
    title = f"{results['benchmark']} / {results['split']}: score per scenario type"
    tables = []
    for g, idx in enumerate(groups):
        table = Table()
        table.add_column("type", width=type_w, no_wrap=True)
        for i in idx:
            table.add_column(escape(rows[i]["policy"]), justify="right", width=col_w[i], overflow="fold")
        for t_i, t in enumerate(types):
            table.add_row(escape(t), *[cells[i][t_i] for i in idx])
        tables.append((title if g == 0 else f"{title} (continued)", table))
    return tables


def per_type_table(results: Mapping[str, Any]):
    """Scenario types as rows, policies as columns, as one table at any width."""
    from rich.markup import escape

    title, table = per_type_tables(results, width=10**6)[0]
    table.title = escape(title)
    return table


def _pack(words: Sequence[str], width: int, sep: str = ", ") -> list[str]:
    """``words`` joined by ``sep`` into lines of at most ``width`` characters, never breaking inside one."""
    lines: list[str] = []
    for w in words:
        if lines and len(lines[-1]) + len(sep) + len(w) <= width:
            lines[-1] += sep + w
        else:
            if lines:
                lines[-1] += sep.rstrip()
            lines.append(w)
    return lines


def print_results(results: Mapping[str, Any], *, per_type: bool = False, width: int = TABLE_WIDTH,
                  file: Any = None) -> None:
    """Print the results tables laid out for ``width`` columns (to ``file``, default stdout): titles, tables,
    then the marks' legend, the key of abbreviated headers (never broken inside an entry) and ``meta.note``."""
    from rich.console import Console
    from rich.text import Text

    console = Console(width=width, file=file)
    tables, lines, key = results_tables(results, width)
    for title, table in tables:
        console.print(Text(title, style="italic"))
        console.print(table)
    for line in lines:
        if key and line.startswith("key: "):
            packed = _pack([f"{a} = {n}" for a, n in key.items()], width - len("key: "))
            for j, part in enumerate(packed):
                console.print(Text(("key: " if j == 0 else "     ") + part))
            continue
        console.print(Text(line))  # plain text, wrapped at the console width
    if per_type:
        for title, table in per_type_tables(results, width):
            console.print(Text(title, style="italic"))
            console.print(table)


def markdown_table(results: Mapping[str, Any]) -> str:
    rows = results["rows"]
    comp_names = sorted({k for r in rows for k in r["components"]})
    notes = row_notes(results)
    head = ["policy", "score", *comp_names, "query %", "avg interval", "ms/frame", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        score = _fmt(r["score"]) + (f" ± {r['score_std']:.2f}" if r.get("score_std") else "")
        note = notes[r["policy"]]
        if note.startswith("best"):
            score = f"**{score}**"
        cells = [r["policy"] + (" (privileged)" if r.get("privileged") else ""), score,
                 *[_fmt(r["components"].get(c), 3) for c in comp_names], _fmt(100 * r["query_rate"], 1),
                 _fmt(r["avg_query_interval"]), _fmt(r["latency_ms_per_frame"]), note]
        lines.append("| " + " | ".join(cells) + " |")
    if (results.get("meta") or {}).get("note"):
        lines += ["", results["meta"]["note"]]
    return "\n".join(lines)


# -- the score-vs-compute picture ---------------------------------------------------------------------------

_KINDS = {  # drawing order = legend order
    "fixed": ({"marker": "o", "s": 36, "color": "tab:blue"}, "fixed schedule (every_K, always, never)"),
    "other": ({"marker": "s", "s": 26, "color": "0.6"}, "other hand-written rows"),
    "learned": ({"marker": "*", "s": 190, "color": "tab:red"}, "learned gate"),
    "collapsed": ({"marker": "*", "s": 190, "facecolors": "none", "edgecolors": "tab:red", "linewidths": 1.2},
                  "learned gate, collapsed to one action"),
    "privileged": ({"marker": "^", "s": 60, "color": "black"}, "privileged (upper bound)"),
}
_LABEL_PRIORITY = {"learned": 0, "collapsed": 0, "privileged": 1, "fixed": 2, "other": 3}


def _kind(row: Mapping[str, Any]) -> str:
    if row.get("learned"):
        return "collapsed" if collapsed_action(row) is not None or collapsed_seeds(row) else "learned"
    if row.get("privileged"):
        return "privileged"
    return "fixed" if is_fixed_schedule(row["policy"]) else "other"


def _overlap(a, b) -> float:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return w * h if w > 0 and h > 0 else 0.0


def _place_labels(ax, items: Sequence[tuple[float, float, str, dict]], obstacles: list) -> list:
    """Annotate ``(x, y, text, text_kwargs)`` items in order, each at the first of a ring of candidate offsets
    whose box stays inside the axes and overlaps no marker, legend or earlier label (else the least-overlapping
    candidate); labels moved away from their point get a thin leader line. Returns the annotations."""
    from matplotlib.text import Text

    renderer = ax.figure.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    placed = list(obstacles)
    dirs = [(1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1)]
    candidates = [(r, cx, cy) for r in (5, 12, 20, 30, 42, 56) for cx, cy in dirs]
    out = []
    for x, y, text, kw in items:
        best = None
        for r, cx, cy in candidates:
            ann = ax.annotate(text, (x, y), xytext=(r * cx, r * cy), textcoords="offset points", fontsize=7,
                              ha={1: "left", -1: "right", 0: "center"}[cx], va={1: "bottom", -1: "top", 0: "center"}[cy],
                              arrowprops=None if r <= 5 else {"arrowstyle": "-", "color": "0.6", "lw": 0.5,
                                                              "shrinkA": 0, "shrinkB": 4},
                              zorder=4, **kw)
            ann.update_positions(renderer)  # an annotation's text lands at its offset only when laid out
            box = Text.get_window_extent(ann, renderer).expanded(1.04, 1.15)
            inside = frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
            cost = sum(_overlap(box, o) for o in placed) + (0.0 if inside else 1e9)
            if best is None or cost < best[0]:
                if best is not None:
                    best[1].remove()
                best = (cost, ann, box)
            else:
                ann.remove()
            if cost == 0.0:
                break
        placed.append(best[2])
        out.append(best[1])
    return out


def score_vs_compute_figure(results: Mapping[str, Any]):
    """The score-vs-slow-usage figure of a results dict: ``(figure, label annotations)``.

    Fixed schedules (``every_K``, ``always``, ``never``) are blue dots with their Pareto front drawn as a staircase
    (at each query rate the best fixed schedule using no more), learned gates red stars (hollow when collapsed to
    one action), privileged rows black triangles, other hand-written rows grey squares; the best non-privileged
    row's label is bold. Labels are placed so that none overlaps another, a marker or the legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.transforms import Bbox

    rows = [r for r in results["rows"] if np.isfinite(r["score"])]
    fig, ax = plt.subplots(figsize=(7.2, 4.8), dpi=120)
    best = best_row(rows)
    for kind, (style, label) in _KINDS.items():
        members = [r for r in rows if _kind(r) == kind]
        if not members:
            continue
        xs = [100 * r["query_rate"] for r in members]
        ys = [r["score"] for r in members]
        ax.scatter(xs, ys, **style, zorder=3, label=label)
        for r, x, y in zip(members, xs, ys):
            if r.get("score_std"):
                ax.errorbar([x], [y], yerr=[r["score_std"]], color="tab:red" if r.get("learned") else "0.4",
                            capsize=3, lw=0.8, zorder=2)
    front = [(100 * r["query_rate"], r["score"]) for r in fixed_front_rows(rows)]
    if front:
        xs, ys = [p[0] for p in front], [p[1] for p in front]
        xs.append(max(100.0, xs[-1]))
        ys.append(ys[-1])
        ax.step(xs, ys, where="post", color="tab:blue", alpha=0.55, lw=1.2, zorder=1,
                label="Pareto front of the fixed schedules")
    scores = [r["score"] for r in rows] or [0.0]
    lo, hi = min(scores), max(scores)
    pad = max(2.0, 0.08 * (hi - lo))
    ax.set_xlim(-5, 105)
    ax.set_ylim(lo - 2.5 * pad, hi + 1.5 * pad)
    ax.set_xlabel("slow usage (query rate) [% of frames]")
    ax.set_ylabel("score")
    ax.set_title(f"{results['benchmark']} / {results['split']}: score vs slow usage")
    ax.grid(alpha=0.3)
    legend = ax.legend(loc="lower right", fontsize=7, framealpha=0.9) if rows else None
    fig.tight_layout()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    obstacles = [legend.get_window_extent(renderer)] if legend is not None else []
    for r in rows:
        px, py = ax.transData.transform((100 * r["query_rate"], r["score"]))
        half = 0.5 * np.sqrt(_KINDS[_kind(r)][0]["s"]) * fig.dpi / 72.0
        obstacles.append(Bbox.from_extents(px - half, py - half, px + half, py + half))
    order = sorted(rows, key=lambda r: (_LABEL_PRIORITY[_kind(r)], -r["score"]))
    items = [(100 * r["query_rate"], r["score"], r["policy"],
              {"fontweight": "bold"} if best is not None and r["policy"] == best["policy"] else {}) for r in order]
    labels = _place_labels(ax, items, obstacles)
    return fig, labels


def plot_score_vs_compute(results: Mapping[str, Any], path: str | Path) -> Path:
    """Write ``score_vs_compute_figure(results)`` to ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig, _ = score_vs_compute_figure(results)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
