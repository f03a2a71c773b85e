"""Equivalent, effective and failure intervals of one episode (paper section 3.2), measured by re-simulation.

For a scene and a base schedule (default ``every_10``), :func:`analyse_scene` runs the episode through the core's
frame step (:class:`~asscg.core.stepper.EpisodeStepper`, synchronous slow calls, the ``GuidanceBuffer`` rules)
with the fast-slow adapter, and at every frame t

* computes a **hypothetical re-query** latent z_t (the slow planner run on the frame's observation, not
  written to the buffer) and its cosine similarity to the buffered latent b_t;
* at candidate frames t = every, 2 * every, ... snapshots the episode (``EpisodeStepper.fork``: world, adapter,
  buffer) and rolls the rest of it out from that state under the other action at t (:class:`ForcedAction`):
  *query at t* (QUERY) where the base does not query, *no query at t* (CACHE, DROP if the buffer is empty) where
  it does; every later frame follows the base schedule. ``delta_t = score(query) - score(no query)`` (one of the
  two branches is the base episode itself). Scores are the benchmark's (``EpisodeStepper.finish``).

Two exact savings: with ``prune`` the rollout is skipped where it cannot produce a failure (a frame where the base
does not query, in an episode whose base score is at most ``tau_perf``: the inserted query would have to score
below 0); its delta is NaN. With ``reuse`` (:func:`analyse_scenes`) the deltas of an earlier run on a coarser
candidate grid are taken over, after checking that the base episode replays identically (same score, same
query frames), so refining ``every`` 10 -> 5 costs only the new candidates.

Intervals, from those measurements:

* **effective** ``[q_k, q_{k+1})``: the cache-validity windows of the base schedule's queries;
* **equivalent**: the part of each effective interval from q_k while ``cos(z_t, z_{q_k}) >= tau_sim``
  (re-querying would not change the guidance);
* **failure**: candidate frames with ``delta_t < -tau_perf`` (a fresh query makes the final score worse by more
  than tau_perf points); consecutive failure frames (one candidate step apart) merge into one interval.

``asscg nuplan-like intervals --scene TYPE/SEED`` prints them and draws the timeline (``timeline.png``).
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from asscg.core.actions import QCD, QCD_SPACE
from asscg.core.io import atomic_write_json
from asscg.core.policies import make_policy
from asscg.core.protocols import Decision, EpisodeContext, GateInput, Scenario
from asscg.core.runtime import RuntimeConfig
from asscg.core.stepper import EpisodeStepper, run_stepper


@dataclass(frozen=True)
class IntervalConfig:
    """Interval thresholds and cost knobs.

    Attributes:
        base: the base schedule (a core policy row: ``every_K``, ``first_then_cache``, ``always``, ``never``).
        tau_sim: cosine similarity at or above which a re-query is equivalent to the buffered guidance.
        tau_perf: score points [0-100 scale] by which a query must worsen the final score to be a failure.
        every: candidate frames for the failure test are t = 0, every, 2 * every, ... [frames].
        max_reuse_age: the buffer's reuse limit [frames] (None = unlimited), as ``runtime.max_reuse_age``.
        prune: skip the rollouts that cannot be failures (see the module docstring); their delta is NaN.
    """

    base: str = "every_10"
    tau_sim: float = 0.95
    tau_perf: float = 1.0
    every: int = 5
    max_reuse_age: int | None = None
    prune: bool = False

    def __post_init__(self):
        if self.every < 1:
            raise ValueError(f"intervals: every must be >= 1, got {self.every}")
        if not (-1.0 <= self.tau_sim <= 1.0):
            raise ValueError(f"intervals: tau_sim must lie in [-1, 1], got {self.tau_sim}")


@dataclass
class SceneIntervals:
    scene_id: str
    scenario_type: str
    base: str
    base_score: float
    query_frames: list[int]
    similarity: list[float]  # cos(z_t, b_t) per frame (nan where the buffer is empty)
    candidates: list[int]
    delta: list[float]  # score(query at t) - score(no query at t) per candidate
    effective: list[tuple[int, int]]
    equivalent: list[tuple[int, int]]
    failure: list[tuple[int, int]]
    failure_frames: list[int]
    config: dict = field(default_factory=dict)

    @property
    def has_failure(self) -> bool:
        return bool(self.failure_frames)


def _cos(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-12 or nb < 1e-12:
        return float("nan")
    return float(a @ b / (na * nb))


class ForcedAction:
    """A gate policy that proposes ``action`` at frame ``frame`` and defers to ``base`` at every other frame: the
    alternative branch of a candidate frame, and the one place that forces an action.

    Args:
        resumed: ``base`` is a copy taken mid-episode (at a snapshot), already reset and advanced to ``frame``;
            ``reset`` then leaves it as it is, so a stateful base continues where the snapshot left it.
    """

    learned = False

    def __init__(self, base: Any, frame: int, action: int, *, resumed: bool = False):
        self.base, self.frame, self.action, self.resumed = base, int(frame), int(action), bool(resumed)
        self.name = f"{base.name}+{QCD_SPACE.members[self.action]}@{self.frame}"
        self.privileged = bool(base.privileged)

    def reset(self, context: EpisodeContext) -> None:
        if not self.resumed:
            self.base.reset(context)

    def act(self, inp: GateInput) -> Decision:
        return Decision(self.action) if inp.frame == self.frame else self.base.act(inp)


class _BaseProbe:
    """The base policy of the measured episode, with the per-frame measurements taken where it decides (after the
    stepper's ``observe``, before the frame's slow call): the hypothetical re-query z_t (the slow planner on this
    frame's observation, not written to the buffer), its cosine to the buffered latent, and at candidate frames a
    snapshot (the stepper forked, the base policy copied)."""

    learned = False

    def __init__(self, base: Any, stepper: EpisodeStepper, every: int):
        self.base, self.stepper, self.every = base, stepper, int(every)
        self.name, self.privileged = base.name, bool(base.privileged)
        self.similarity: list[float] = []
        self.snapshots: dict[int, tuple[EpisodeStepper, Any]] = {}

    def reset(self, context: EpisodeContext) -> None:
        self.base.reset(context)

    def act(self, inp: GateInput) -> Decision:
        st = self.stepper
        z_t = st.adapter.query_slow(st.obs, st.tokens).latent
        self.similarity.append(float("nan") if st.buffer.empty else _cos(z_t, st.buffer.reference()))
        if inp.frame > 0 and inp.frame % self.every == 0:  # frame 0 is no candidate (as before v2)
            self.snapshots[inp.frame] = (st.fork(), copy.deepcopy(self.base))
        return self.base.act(inp)


def _score(ep, what: str) -> float:
    if ep.failed:
        raise RuntimeError(f"intervals: {what} of {ep.scene_id} failed: {ep.result.reason}")
    return float(ep.score)


def _spans(frames: Sequence[int], n: int) -> list[tuple[int, int]]:
    q = sorted(frames)
    return [(a, (q[i + 1] if i + 1 < len(q) else n)) for i, a in enumerate(q)]


def analyse_scene(scenario: Scenario, cfg: IntervalConfig = IntervalConfig(), *, bench=None, adapter=None,
                  known: "SceneIntervals | None" = None) -> SceneIntervals:
    """Measure the intervals of one scene (see the module docstring).

    Args:
        bench, adapter: a forkable benchmark and adapter (default: the nuplan_like benchmark and fast-slow adapter).
        known: an earlier measurement of this scene with the same base, thresholds and reuse age; its finite
            deltas are taken over for the candidate frames both runs share.

    Raises:
        ValueError: ``known`` is for another scene or its base episode does not replay identically.
        RuntimeError: the base episode or a rollout failed (the world, the encoder or the fast planner raised).
    """
    # lazy: the defaults load highway-env and the fast planner; callers that pass both never need them
    if bench is None:
        from ..benchmark import NuplanLikeBenchmark

        bench = NuplanLikeBenchmark()
    if adapter is None:
        from ..fastslow.adapter import FastSlowAdapter

        adapter = FastSlowAdapter(bench)
    runtime = RuntimeConfig(mode="sync", max_reuse_age=cfg.max_reuse_age)
    stepper = EpisodeStepper(bench, adapter, scenario, space=QCD_SPACE, policy_name=cfg.base, runtime=runtime,
                             forkable=True).start()
    probe = _BaseProbe(make_policy(cfg.base), stepper, cfg.every)
    base = run_stepper(stepper, probe)
    base_score = _score(base, "the base episode")
    query_frames = [f.frame for f in base.frames if f.used == "fresh"]
    n = bench.n_frames
    sims = probe.similarity
    reused: dict[int, float] = {}
    if known is not None:
        if known.scene_id != scenario.scene_id:
            raise ValueError(f"intervals: reuse of {known.scene_id} offered for {scenario.scene_id}")
        if known.query_frames != query_frames or abs(known.base_score - base_score) > 1e-6:
            raise ValueError(f"intervals: {scenario.scene_id} does not replay the earlier base episode (score "
                             f"{known.base_score:.4f} -> {base_score:.4f}, queries {len(known.query_frames)} -> "
                             f"{len(query_frames)}); its deltas cannot be reused")
        reused = {t: d for t, d in zip(known.candidates, known.delta) if np.isfinite(d)}
    deltas = []
    cands = sorted(probe.snapshots)
    for t in cands:
        snap, policy = probe.snapshots.pop(t)  # each snapshot rolls out once; drop it as soon as it is used
        base_queried = t in query_frames
        if t in reused:
            deltas.append(reused[t])
            continue
        if cfg.prune and not base_queried and base_score <= cfg.tau_perf:
            deltas.append(float("nan"))  # the inserted query would need a score below 0 to be a failure
            continue
        # the other branch: no query where the base queried (CACHE, DROP on an empty buffer), else a query
        other = (QCD.DROP if snap.buffer.empty else QCD.CACHE) if base_queried else QCD.QUERY
        alt_score = _score(run_stepper(snap, ForcedAction(policy, t, other, resumed=True)), f"the rollout at {t}")
        q_score, nq_score = (base_score, alt_score) if base_queried else (alt_score, base_score)
        deltas.append(q_score - nq_score)
    effective = _spans(query_frames, n)
    equivalent = []
    for a, b in effective:
        end = a + 1
        while end < b and end < len(sims) and np.isfinite(sims[end]) and sims[end] >= cfg.tau_sim:
            end += 1
        equivalent.append((a, end))
    fail = [t for t, d in zip(cands, deltas) if d < -cfg.tau_perf]
    failure: list[tuple[int, int]] = []
    for t in fail:
        if failure and t - failure[-1][1] <= 0:
            failure[-1] = (failure[-1][0], t + cfg.every)
        else:
            failure.append((t, t + cfg.every))
    return SceneIntervals(scenario.scene_id, scenario.scenario_type, cfg.base, base_score, query_frames, sims, cands,
                          deltas, effective, equivalent, failure, fail, asdict(cfg))


def draw_timeline(res: SceneIntervals, path: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(res.similarity)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(11, 4.2), sharex=True, gridspec_kw={"height_ratios": [1.3, 1]})
    for i, (a, b) in enumerate(res.effective):
        ax1.barh(2, b - a, left=a, height=0.6, color=("#9ecae1" if i % 2 else "#6baed6"), edgecolor="k", lw=0.3)
    for a, b in res.equivalent:
        ax1.barh(1, b - a, left=a, height=0.6, color="#74c476", edgecolor="k", lw=0.3)
    for a, b in res.failure:
        ax1.barh(0, b - a, left=a, height=0.6, color="#de2d26", edgecolor="k", lw=0.3)
    ax1.vlines(res.query_frames, 2.35, 2.6, color="k", lw=1)
    ax1.set_yticks([0, 1, 2], ["failure", "equivalent", "effective"])
    ax1.set_ylim(-0.5, 2.7)
    ax1.set_title(f"{res.scene_id}  base={res.base}  score={res.base_score:.1f}  (ticks: queries)")
    ax2.plot(range(n), res.similarity, color="#31a354", lw=1, label="cos(re-query, buffer)")
    ax2.axhline(res.config.get("tau_sim", 0.95), color="#31a354", ls=":", lw=0.8)
    ax2.set_ylabel("cos", color="#31a354")
    ax3 = ax2.twinx()
    ax3.bar(res.candidates, res.delta, width=max(1, res.config.get("every", 5)) * 0.6,
            color=["#de2d26" if t in res.failure_frames else "#bdbdbd" for t in res.candidates])
    ax3.axhline(-res.config.get("tau_perf", 1.0), color="#de2d26", ls=":", lw=0.8)
    ax3.set_ylabel("score(query) - score(no query)")
    ax2.set_xlabel("frame")
    ax2.set_xlim(0, n)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def format_intervals(res: SceneIntervals) -> str:
    fmt = lambda spans: ", ".join(f"[{a},{b})" for a, b in spans) or "none"  # noqa: E731
    finite = [d for d in res.delta if np.isfinite(d)]
    worst = min(finite) if finite else float("nan")
    lines = [f"scene {res.scene_id} ({res.scenario_type}), base {res.base}: score {res.base_score:.2f}, "
             f"{len(res.query_frames)} queries",
             f"  effective intervals : {fmt(res.effective)}",
             f"  equivalent intervals: {fmt(res.equivalent)}",
             f"  failure intervals   : {fmt(res.failure)}  (worst delta {worst:+.2f} points)",
             "  delta per candidate : " + " ".join(f"{t}:{d:+.1f}" for t, d in zip(res.candidates, res.delta))]
    return "\n".join(lines)


def statistics(results: Sequence[SceneIntervals], tau_perf: float) -> dict[str, Any]:
    n = len(results)
    with_fail = [r.scene_id for r in results if r.has_failure]
    eq_len = [b - a for r in results for a, b in r.equivalent]
    ef_len = [b - a for r in results for a, b in r.effective]
    deltas = [d for r in results for d in r.delta if np.isfinite(d)]  # pruned candidates are NaN
    return {"n_scenes": n, "scenes_with_failure": len(with_fail), "fraction_with_failure": len(with_fail) / max(1, n),
            "failure_scenes": with_fail, "tau_perf": tau_perf,
            "mean_equivalent_len": float(np.mean(eq_len)) if eq_len else 0.0,
            "mean_effective_len": float(np.mean(ef_len)) if ef_len else 0.0,
            "fraction_candidates_query_worse": float(np.mean([d < -tau_perf for d in deltas])) if deltas else 0.0,
            "fraction_candidates_query_better": float(np.mean([d > tau_perf for d in deltas])) if deltas else 0.0,
            "per_type_failure": {t: sum(r.has_failure for r in results if r.scenario_type == t)
                                 for t in sorted({r.scenario_type for r in results})}}


def _scene_path(out: Path, scene_id: str) -> Path:
    return out / "scenes" / f"{scene_id.replace('/', '_')}.json"


def _analyse_one(job: tuple) -> dict:
    """Worker entry point (picklable): (scenario, config, known[, suite]) -> one scene's intervals as a dict.
    ``suite``: options / adapter / adapter options of the suite to measure with (absent or None: the default
    benchmark and fast-slow adapter)."""
    scenario, cfg, known, *rest = job
    suite = rest[0] if rest else None
    bench = adapter = None
    if suite:
        from asscg.core.suite import make_adapter, make_suite

        bench = make_suite("nuplan_like", suite.get("options") or {}).benchmark
        adapter, _ = make_adapter("nuplan_like", suite.get("options") or {}, suite.get("adapter"),
                                  suite.get("adapter_options") or {})
    res = asdict(analyse_scene(scenario, IntervalConfig(**cfg), bench=bench, adapter=adapter,
                               known=_from_dict(known) if known else None))
    return {**res, "suite": dict(suite or {})}


_DEFAULTS = asdict(IntervalConfig())


def _config_of(d: dict, path: Path) -> dict:
    """The recorded config of a result file, with fields added since it was written at their defaults."""
    cfg = d.get("config")
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: no 'config' recorded; not an intervals result file")
    return {**_DEFAULTS, **cfg}


#: config fields that change which candidates are measured but not what a measured delta is
_GRID_FIELDS = ("every", "prune")


def _from_dict(d: dict) -> SceneIntervals:
    d = dict(d)
    d.pop("suite", None)
    for k in ("effective", "equivalent", "failure"):
        d[k] = [tuple(x) for x in d[k]]
    return SceneIntervals(**d)


def analyse_scenes(scenes: Sequence[Scenario], out: str | Path, cfg: IntervalConfig = IntervalConfig(), *,
                   executor: str = "local", workers: int | None = 1, chunk: int = 4,
                   reuse: str | Path | None = None, suite: dict | None = None) -> list[SceneIntervals]:
    """Analyse (or resume) many scenes through the core executor, one result file per scene.

    Every finished scene is written atomically to ``out/scenes/<scene>.json`` as soon as its chunk completes; a
    rerun with the same config skips those scenes, one with a different config refuses to mix them (ValueError).

    Args:
        reuse: the output directory of an earlier run whose config differs at most in ``every`` / ``prune``;
            its measured deltas are taken over where the candidate frames coincide (the base episode is
            replayed and checked first). Scenes it lacks are measured in full.
        suite: ``{"options", "adapter", "adapter_options"}`` of the nuplan_like suite to measure with (a run
            config's ``benchmark`` section); None = the default benchmark and fast-slow adapter. Recorded per
            scene; a rerun with another suite refuses to mix them.
    """
    from asscg.core.executor import make_executor

    out = Path(out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    want = asdict(cfg)
    done: dict[str, SceneIntervals] = {}
    for sc in scenes:
        path = _scene_path(out, sc.scene_id)
        if path.is_file():
            d = json.loads(path.read_text())
            if _config_of(d, path) != want:
                raise ValueError(f"{path} was measured with {d.get('config')}, not {want}; use another --out")
            if d.get("suite", {}) != dict(suite or {}):
                raise ValueError(f"{path} was measured with benchmark settings {d.get('suite', {})}, not "
                                 f"{dict(suite or {})}; use another --out")
            done[sc.scene_id] = _from_dict(d)
    todo = [sc for sc in scenes if sc.scene_id not in done]
    known: dict[str, dict] = {}
    if reuse is not None:
        same = {k: v for k, v in want.items() if k not in _GRID_FIELDS}
        for sc in todo:
            path = _scene_path(Path(reuse), sc.scene_id)
            if path.is_file():
                d = json.loads(path.read_text())
                got = {k: v for k, v in _config_of(d, path).items() if k not in _GRID_FIELDS}
                if got != same:
                    raise ValueError(f"{path} was measured with {d.get('config')}; only 'every' and 'prune' may "
                                     f"differ from {want} for its deltas to be reused")
                known[sc.scene_id] = d
    ex = make_executor(executor, workers)
    try:
        for i in range(0, len(todo), chunk):
            batch = todo[i:i + chunk]
            jobs = [(sc, want, known.get(sc.scene_id), *([suite] if suite else [])) for sc in batch]
            for sc, d in zip(batch, ex.map(_analyse_one, jobs, desc=f"intervals {len(done)}/{len(scenes)}")):
                atomic_write_json(_scene_path(out, sc.scene_id), d)
                done[sc.scene_id] = _from_dict(d)
    finally:
        ex.close()
    return [done[sc.scene_id] for sc in scenes]


def save(results: Sequence[SceneIntervals], out: str | Path, tau_perf: float) -> dict[str, Any]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stats = statistics(results, tau_perf)
    atomic_write_json(out / "intervals.json", {"scenes": [asdict(r) for r in results], "statistics": stats})
    return stats


def load(out: str | Path) -> dict[str, Any]:
    return json.loads((Path(out) / "intervals.json").read_text())
