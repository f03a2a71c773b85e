"""The training and evaluation pipeline, stage by stage, for any suite (closed loop or one shot).

0. the suite's optional *prepare* stage (e.g. training a one-shot benchmark's branches);
1. ``collect_schedules``: every training scene under each fixed stride K and Never (the SFT label source).
2. ``train_sft``: per scene the best schedule's actions are the labels; one gate per training seed.
3. ``collect_behaviour`` + ``train_rl``: rounds of (roll the current gate out R times per scene with the
   entropy-shaped behaviour policy; offline GRPO or PPO on the logs, KL to the SFT reference). All seeds and
   algorithms go round by round together, and a round's updates run side by side in the executor's workers
   (``train_rl_stages``; the workers read the behaviour logs from the run directory, so Ray workers must see it).
4. ``evaluate``: every policy row on the test split into ``results.json``.

Every stage writes into the run directory and is resumable: logs skip episodes already written, trained
checkpoints are reused, so an interrupted run picks up where it stopped -- but only for the configuration that
made them (``asscg.core.stages``): a stage made with other settings is refused, naming the keys, or recomputed
with ``force``.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from .. import __version__
from .actions import ActionSpace
from .config import save_resolved, to_dict
from .data import RolloutWriter, completed_episode_ids, read_episodes
from .episode_cache import EpisodeCache, task_key
from .executor import Executor, WorkerError, make_executor
from .gate import GateConfig, GateNetwork
from .policies import MissingSignal, check_policy_name
from .protocols import Scenario
from .records import EpisodeArrays, EpisodeRecord
from .report import aggregate, flag_collapse, write_results
from .runtime import RuntimeConfig
from .sampling import BehaviourConfig
from .stages import (BEHAVIOUR_KEYS, INIT_KEYS, RL_KEYS, RL_ONLY_BEHAVIOUR_KEYS, RL_ONLY_KEYS, SCHEDULE_KEYS, SFT_KEYS,
                     StageBook)
from .suite import make_adapter, make_suite, resolved_options
from .tasks import EpisodeTask, GroupTask, PolicySpec, SuiteRef, load_gate, run_group_task, run_task, save_gate
from .train.rl import RL_ALGOS, RLConfig, train_rl
from .train.sft import SFTConfig, best_schedule_labels, train_sft

log = logging.getLogger("asscg")


@dataclass
class BenchmarkSpec:
    """Which suite to run.

    Attributes:
        name: registered benchmark (or ``module:attr`` / ``file.py:attr`` of a ``SuiteFactory``).
        options: the suite's typed options (loaded strictly by the suite's factory when the run starts).
        adapter: a registered adapter name or import path to use instead of the suite's own adapter.
        adapter_options: keyword options of the adapter factory (the suite's own adapter, or ``adapter``).
    """

    name: str = "synthetic"
    options: dict[str, Any] = field(default_factory=dict)
    adapter: str | None = None
    adapter_options: dict[str, Any] = field(default_factory=dict)


@dataclass
class CollectConfig:
    """Fixed-schedule (SFT label) and behaviour-rollout collection.

    Attributes:
        split: the training split (None = the suite's).
        strides: the fixed query strides K [frames] of the SFT label pool (Never is always added).
        rollouts: behaviour rollouts R per training scene and round.
        max_per_type: use only the first N training scenes of each type (None = all).
        chunk: episodes per executor batch (results are logged after each batch, so collection resumes).
    """

    split: str | None = None
    strides: tuple[int, ...] = (1, 3, 5, 10, 20, 50, 100)
    rollouts: int = 10
    max_per_type: int | None = None
    chunk: int = 64

    def __post_init__(self):
        if not self.strides or any(int(k) < 1 for k in self.strides):
            raise ValueError(f"collect.strides must be positive integers, got {self.strides}")
        if self.rollouts < 1:
            raise ValueError(f"collect.rollouts must be >= 1, got {self.rollouts}")


@dataclass
class TrainConfig:
    """Which learned gates to train.

    Attributes:
        seeds: training seeds; learned rows report mean ± std over them.
        algos: RL algorithms after SFT ("grpo", "ppo"; rows sft_grpo, sft_ppo); empty = SFT only.
        rl_only: RL algorithms trained from an untrained gate instead (rows grpo, ppo; the paper's NAVSIM gate
            is trained with RL only): the same rounds and settings, the behaviour of round 0 is the untrained
            gate's and the KL reference is that gate.
        rounds: collect -> train rounds per algorithm.
        allowed_actions: restrict the gate's actions (e.g. [0, 1] = without DROP); None = all.
    """

    seeds: tuple[int, ...] = (0,)
    algos: tuple[str, ...] = ("grpo", "ppo")
    rl_only: tuple[str, ...] = ()
    rounds: int = 2
    allowed_actions: tuple[int, ...] | None = None

    def __post_init__(self):
        for field_name in ("algos", "rl_only"):
            for algo in getattr(self, field_name):
                if algo not in RL_ALGOS:
                    raise ValueError(f"train.{field_name}: unknown algorithm {algo!r}; expected grpo or ppo")
        if self.rounds < 1:
            raise ValueError(f"train.rounds must be >= 1, got {self.rounds}")
        if not self.seeds:
            raise ValueError("train.seeds must list at least one seed")


@dataclass
class EvalConfig:
    """Evaluation rows.

    Attributes:
        split: the evaluation split (None = the suite's test split).
        policies: fixed / hand-designed rows ("every_K" for the strides), suite extras ("optimum"), and
            "oracle": per scene the best of the fixed schedule rows evaluated with it (privileged).
        learned: learned rows to evaluate when their checkpoints exist ("sft", "sft_ppo", "sft_grpo"; the RL-only
            "grpo", "ppo").
        random_seeds: rollout seeds averaged for the random rows.
        max_per_type: use only the first N scenes of each type.
        planners: the suite's reference planners to add as rows (each run alone with ``never``).
        save_episodes: also write every evaluated episode's per-frame states to ``OUT/episodes/`` (suites that
            declare ``Capability.SAVE_EPISODE``, e.g. nuplan_like).
        also_splits: further splits the demo evaluates after ``split``, into ``results_<split>.json``.
        note: one line printed under the results table and kept in ``results.json``'s meta (a quick preset says
            there what its full preset reaches, and with which command).
        runtime: the slow-execution settings every evaluation episode runs under, when they differ from the
            ``runtime`` the gates were trained with: a probe such as every Query delayed by 3 frames
            (``eval.runtime={mode: delayed, delay_frames: 3}``). None = ``runtime``. Recorded in the results' meta.
    """

    split: str | None = None
    policies: tuple[str, ...] = ("always", "never", "every_1", "every_3", "every_5", "every_10", "every_20",
                                 "every_50", "every_100", "first_then_cache", "random_uniform", "random_matched",
                                 "difficulty", "uncertainty")
    learned: tuple[str, ...] = ("sft", "sft_ppo", "sft_grpo")
    planners: tuple[str, ...] = ()
    random_seeds: int = 3
    max_per_type: int | None = None
    save_episodes: bool = False
    also_splits: tuple[str, ...] = ()
    note: str = ""
    runtime: RuntimeConfig | None = None


@dataclass
class PipelineConfig:
    """Everything a run needs; presets in ``configs/`` fill it, ``a.b=value`` overrides refine it."""

    benchmark: BenchmarkSpec = field(default_factory=BenchmarkSpec)
    gate: GateConfig = field(default_factory=GateConfig)
    sft: SFTConfig = field(default_factory=SFTConfig)
    rl: RLConfig = field(default_factory=RLConfig)
    behaviour: BehaviourConfig = field(default_factory=BehaviourConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    collect: CollectConfig = field(default_factory=CollectConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    executor: str = "local"
    workers: int | None = None


# -- helpers ------------------------------------------------------------------------------------------------

class Run:
    """A run directory plus the objects a pipeline needs (suite, adapter, executor).

    The suite's options are resolved (defaults filled in, unknown keys refused) and recorded in
    ``OUT/config.yaml`` (at once in a new folder; in a used one once a stage is claimed, ``save_config``); the suite's
    prepare stage, if any, runs here and its adapter options are recorded too.
    """

    def __init__(self, cfg: PipelineConfig, out: str | Path, executor: Executor | None = None,
                 force: bool = False):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        b = cfg.benchmark
        options = resolved_options(b.name, b.options)
        self.suite = make_suite(b.name, options)
        if self.suite.prepare is not None:
            adapter_options = {**self.suite.prepare(self.out), **b.adapter_options}
        else:
            adapter_options = dict(b.adapter_options)
        self.cfg = dataclasses.replace(cfg, benchmark=dataclasses.replace(b, options=options,
                                                                           adapter_options=adapter_options))
        self.ref = SuiteRef(b.name, options, b.adapter, adapter_options)
        # the suite's own adapter only: another adapter's files are its author's to name
        self.assets = dict(self.suite.assets(adapter_options)) if self.suite.assets and not b.adapter else {}
        self.adapter, _ = self.ref.adapter_and_privileged()
        self.space = self.suite.space
        self.action_names = list(self.space.members)
        self.executor = executor or make_executor(cfg.executor, cfg.workers)
        self.models_dir = self.out / "models"
        self.stages = StageBook(self.out, stage_config(self.cfg, self.assets), force, _STAGE_DEFAULTS,
                                on_claim=self.save_config)
        self._episodes: EpisodeCache | None = None
        self._config_saved = False
        if not (self.out / "config.yaml").is_file():  # a new folder records its config at once
            self.save_config()

    def save_config(self) -> None:
        """Write ``OUT/config.yaml``: once a stage has been claimed for this config, or an evaluation-only folder
        writes its results, so that a command refused for another configuration leaves the folder's record be."""
        if not self._config_saved:
            save_resolved(self.cfg, self.out)
            self._config_saved = True

    def close(self) -> None:
        self.executor.close()

    def scenarios(self, split: str, max_per_type: int | None) -> list[Scenario]:
        scenes = list(self.suite.benchmark.scenarios(split))
        if max_per_type is None:
            return scenes
        taken: dict[str, int] = {}
        out = []
        for s in scenes:
            if taken.get(s.scenario_type, 0) < max_per_type:
                taken[s.scenario_type] = taken.get(s.scenario_type, 0) + 1
                out.append(s)
        return out

    def task(self, policy: PolicySpec, scenario: Scenario, seed: int, rollout: int, *, keep: bool = False,
             salt: int = 3, adapter: str | None = None, save: str = "",
             runtime: RuntimeConfig | None = None) -> EpisodeTask:
        """``save``: a row name; with ``eval.save_episodes`` its episodes go to ``OUT/episodes/<row>/``.
        ``runtime``: the episode's slow-execution settings (None = the run's ``runtime``)."""
        episodes = str(self.out / "episodes" / save) if save and self.cfg.eval.save_episodes else ""
        ref = self.ref if adapter is None else dataclasses.replace(self.ref, adapter=adapter)
        return EpisodeTask(ref, policy, scenario, seed, rollout, runtime_changes(runtime or self.cfg.runtime), keep,
                           salt, episodes)

    def run(self, tasks: Sequence[EpisodeTask], desc: str) -> list[Any]:
        return self.executor.map(run_task, list(tasks), desc=desc)

    def run_cached(self, tasks: Sequence[EpisodeTask], desc: str) -> list[EpisodeRecord]:
        """``run`` for evaluation: episodes finished by an earlier command on this folder (same task, same gate
        weights, same suite assets) come from ``OUT/eval_episodes``; the rest run in batches of
        ``collect.chunk``, each stored as it finishes, so an interrupted evaluation resumes. Tasks that save
        their per-frame episode files always run."""
        if self._episodes is None:  # read once per run: every row's evaluation looks its episodes up here
            self._episodes = EpisodeCache(self.out / "eval_episodes")
        cache = self._episodes
        context = {"assets": self.assets, "package_version": __version__}
        keys = [None if t.save_episodes else task_key(t, context) for t in tasks]
        out: list[EpisodeRecord | None] = [cache.get(k) if k in cache else None for k in keys]
        todo = [i for i, ep in enumerate(out) if ep is None]
        if len(todo) < len(tasks):
            log.info("%s: %d of %d episodes from %s", desc, len(tasks) - len(todo), len(tasks), cache.root)
        chunk = max(1, self.cfg.collect.chunk)
        for j in range(0, len(todo), chunk):
            idx = todo[j:j + chunk]
            eps = self.executor.map(run_task, [tasks[i] for i in idx],
                                    desc=desc if len(todo) <= chunk else f"{desc} {j}/{len(todo)}")
            cache.put((keys[i], ep) for i, ep in zip(idx, eps) if keys[i] is not None)
            for i, ep in zip(idx, eps):
                out[i] = ep
        return out

    def ckpt(self, row: str, seed: int) -> Path:
        return self.models_dir / f"{row}_seed{seed}"


_FAULT_FIELDS = ("fault_rate", "fault_kind", "fault_delay_s", "fault_seed")


def runtime_changes(rt: RuntimeConfig) -> dict[str, Any]:
    """The runtime fields that differ from ``RuntimeConfig()``'s defaults, by name (episode tasks carry only
    these, so a suite's own runtime defaults still apply to the rest)."""
    default = RuntimeConfig()
    return {f.name: getattr(rt, f.name) for f in dataclasses.fields(rt) if getattr(rt, f.name) != getattr(default, f.name)}


def stage_config(cfg: PipelineConfig, assets: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The config as stage records see it: fault-drill settings at their defaults are left out, so folders made
    before those options existed stay reusable (a drill's settings are recorded and kept apart); the suite's
    ``assets`` (e.g. its weights' sha256), where it names any, join the benchmark section."""
    data = to_dict(cfg)
    if assets:
        data["benchmark"]["assets"] = dict(assets)
    changed = runtime_changes(cfg.runtime)
    for name in _FAULT_FIELDS:
        if name not in changed:
            data["runtime"].pop(name, None)
    return data


#: The default config as stage records see it: what a record made before an option existed was made with.
_STAGE_DEFAULTS = stage_config(PipelineConfig())


def _episode_ids(task) -> list[str]:
    if isinstance(task, GroupTask):
        return [f"{task.scenario.scene_id}/{task.policy.name}/{r}" for r in task.rollouts]
    return [f"{task.scenario.scene_id}/{task.policy.name}/{task.rollout}"]


def _collect(run: Run, log_dir: Path, tasks: list, desc: str,
             load: bool = True) -> list[EpisodeArrays] | list[str]:
    """Run tasks that keep features and log their arrays; skips episodes already in the log (resume). Returns the
    tasks' logged episodes, or with ``load=False`` their ids."""
    done = completed_episode_ids(log_dir) if log_dir.exists() else set()
    todo = [t for t in tasks if not set(_episode_ids(t)) <= done]
    n_failed = 0
    group = bool(todo) and isinstance(todo[0], GroupTask)
    chunk = max(1, run.cfg.collect.chunk // (len(todo[0].rollouts) if group else 1))
    with RolloutWriter(log_dir) as writer:
        for i in range(0, len(todo), chunk):
            batch = todo[i : i + chunk]
            if group:
                results = [x for xs in run.executor.map(run_group_task, batch, desc=f"{desc} {i}/{len(todo)}") for x in xs]
            else:
                results = run.run(batch, f"{desc} {i}/{len(todo)}")
            for ep, arrays in results:
                if arrays is None:
                    n_failed += 1
                    log.warning("episode %s failed and is not logged: %s", ep.episode_id, ep.result.reason)
                    continue
                writer.add(arrays)
            writer.flush()  # each batch is on disk before the next starts: a kill loses one batch at most
    if n_failed:
        log.warning("%s: %d episodes failed", desc, n_failed)
    wanted = {eid for t in tasks for eid in _episode_ids(t)}
    if not load:
        logged = completed_episode_ids(log_dir)
        return [eid for t in tasks for eid in _episode_ids(t) if eid in logged]
    return [e for e in read_episodes(log_dir) if e.episode_id in wanted]


# -- stages -------------------------------------------------------------------------------------------------

def collect_schedules(run: Run) -> list[EpisodeArrays]:
    """Stage 1: every training scene under each fixed stride and Never (features logged)."""
    c = run.cfg.collect
    policies = [PolicySpec("fixed", f"every_{k}") for k in c.strides] + [PolicySpec("fixed", "never")]
    scenes = run.scenarios(c.split or run.suite.splits.train, c.max_per_type)
    tasks = [run.task(p, s, seed=0, rollout=0, keep=True) for s in scenes for p in policies]
    log_dir = run.out / "logs" / "schedules"
    run.stages.claim("schedules", SCHEDULE_KEYS, [log_dir])
    return _collect(run, log_dir, tasks, "schedules")


def _new_gate(run: Run, seed: int) -> GateNetwork:
    torch.manual_seed(seed)
    a = run.adapter
    return GateNetwork(run.cfg.gate, a.token_dim, a.guidance_dim, a.cue_dim, run.space.n)


def check_gate(run: Run, stem: Path) -> None:
    """Refuse a checkpoint that does not fit this run's adapter and action space (raises CheckpointMismatch)."""
    a = run.adapter
    load_gate(stem, expected={"action_space": run.space.name, "token_dim": a.token_dim,
                              "guidance_dim": a.guidance_dim, "cue_dim": a.cue_dim})


def train_sft_stage(run: Run, schedules: list[EpisodeArrays], seed: int) -> Path:
    """Stage 2: SFT on the best fixed schedule of each scene; returns the checkpoint stem."""
    stem = run.ckpt("sft", seed)
    run.stages.claim(stem.name, SFT_KEYS, _checkpoint_files(stem))
    if stem.with_suffix(".json").exists():
        return stem
    c = run.cfg.sft
    labels = best_schedule_labels(schedules, run.space.costly, null_action=run.space.null if c.null_last_on_tie else None,
                                  skip_uninformative=c.skip_uninformative, tie_break=c.tie_break)
    if not labels:
        raise ValueError(f"sft: no training scene is labelled: every one of the {len(schedules)} schedule episodes "
                         "ties with the others of its scene (sft.skip_uninformative=true leaves such scenes out)")
    log.info("sft: %d labelled scenes", len(labels))
    model = _new_gate(run, seed)
    stats = train_sft(model, labels, dataclasses.replace(run.cfg.sft, seed=seed), progress=True)
    save_gate(stem, model, run.space, {"row": "sft", "seed": seed, "sft": to_dict(run.cfg.sft),
                                       "train_stats": {"loss": stats.loss[-1], "accuracy": stats.accuracy[-1]}})
    return stem


def collect_behaviour(run: Run, stem: Path, tag: str, seed: int, round_idx: int,
                      scenes: Sequence[Scenario] | None = None, load: bool = True) -> list[EpisodeArrays] | list[str]:
    """R behaviour rollouts of the gate ``stem`` on every training scene (or on ``scenes``, e.g. one fold); returns
    the episodes, or with ``load=False`` only their ids (the trainer reads them from the log)."""
    c = run.cfg.collect
    spec = PolicySpec("learned", tag, checkpoint=str(stem), sample=True,
                      behaviour=dataclasses.asdict(run.cfg.behaviour), allowed_actions=run.cfg.train.allowed_actions)
    if scenes is None:
        scenes = run.scenarios(c.split or run.suite.splits.train, c.max_per_type)
    # The R rollouts of a scene run in lockstep: one batched gate call per frame for all of them.
    tasks = [GroupTask(run.ref, spec, s,
                       tuple(seed * 1_000_003 + round_idx * 10_007 + r for r in range(c.rollouts)),
                       tuple(range(c.rollouts)), runtime_changes(run.cfg.runtime), True, 11) for s in scenes]
    return _collect(run, run.out / "logs" / f"{tag}_seed{seed}_round{round_idx}", tasks, f"{tag} round {round_idx}",
                    load=load)


@dataclass(frozen=True)
class RLRoundJob:
    """One round of offline RL for one (algorithm, seed): a picklable job, so the rounds of several seeds and
    algorithms train side by side in the executor's workers (each reads its own behaviour log from disk).

    Attributes:
        start: checkpoint stem the round starts from (the SFT gate, or the previous round's).
        reference: the frozen SFT gate of the KL term.
        log_dir: the round's behaviour log.
        episode_ids: the log's episodes this round trains on.
        out: checkpoint stem the round writes.
        rl: the round's RL config (algorithm and seed filled in).
        cost_action: the action space's costly action id (charged ``rl.lambda_call``).
        space: the run's action space, recorded in the checkpoint.
        meta: extra checkpoint metadata (row, seed, round).
        progress: show the update's progress bar (only when it runs alone, in-process).
    """

    start: str
    reference: str
    log_dir: str
    episode_ids: tuple[str, ...]
    out: str
    rl: RLConfig
    cost_action: int
    space: ActionSpace
    meta: dict
    progress: bool = False


def train_rl_round(job: RLRoundJob) -> str:
    """Run one ``RLRoundJob`` (in a worker or in-process); returns the written checkpoint stem."""
    wanted = set(job.episode_ids)
    episodes = [e for e in read_episodes(Path(job.log_dir)) if e.episode_id in wanted]
    reference, _ = load_gate(job.reference)
    model, _ = load_gate(job.start)
    model.train()
    stats = train_rl(model, reference, episodes, job.rl, cost_action=job.cost_action, progress=job.progress)
    save_gate(job.out, model, job.space, {**job.meta, "rl": to_dict(job.rl), "train_stats": stats.last})
    return job.out


def train_rl_stages(run: Run, algos: Sequence[str], seeds: Sequence[int], base: str = "sft"
                    ) -> dict[tuple[str, int], Path]:
    """Stage 3 for every (algorithm, seed): rounds of behaviour collection and offline RL from each seed's SFT
    gate (``base`` "sft": rows sft_<algo>) or from an untrained gate (``base`` "init": the RL-only rows <algo>);
    returns the final checkpoint per pair.

    The pairs advance in lockstep, round by round: each pair's behaviour rollouts run through the executor (in
    parallel over scenes), then every pair's update of that round runs as one job of a single executor call, so
    the updates of different seeds and algorithms use all workers (one by one, an update leaves all but one core
    idle). Each update is seeded by its own config; the order in which they run does not change any result.

    Round 0 rolls out the seed's starting gate with the same rollout seeds whatever the algorithm, so its episodes
    are the same for GRPO and PPO: they are collected once per seed (``logs/{base}_seed{S}_round0``) and both
    train on them, which halves the behaviour rollouts of a one-round run."""
    if base not in ("sft", "init"):
        raise ValueError(f"train_rl_stages: base must be 'sft' or 'init', got {base!r}")
    behaviour_keys, rl_keys = (BEHAVIOUR_KEYS, RL_KEYS) if base == "sft" else (RL_ONLY_BEHAVIOUR_KEYS, RL_ONLY_KEYS)
    pending: list[tuple[str, int]] = []
    finals: dict[tuple[str, int], Path] = {}
    for algo in algos:
        for seed in seeds:
            row = _rl_row(algo, base)
            final = run.ckpt(row, seed)
            shared = _behaviour_log(run, row, seed, 0, base)
            run.stages.claim(shared.name, behaviour_keys, [shared])
            rounds = [p for r in range(max(run.cfg.train.rounds, _last_round(run, row, seed) + 1))
                      for p in _checkpoint_files(run.ckpt(f"{row}_round{r}", seed))
                      + [_behaviour_log(run, row, seed, r, base)] if p != shared]
            run.stages.claim(final.name, rl_keys, _checkpoint_files(final) + rounds)
            finals[(algo, seed)] = final
            if not final.with_suffix(".json").exists():
                check_gate(run, _start_gate(run, base, seed))
                pending.append((algo, seed))
    for r in range(run.cfg.train.rounds):
        jobs = []
        for algo, seed in pending:
            row = _rl_row(algo, base)
            stem = run.ckpt(f"{row}_round{r}", seed)
            if stem.with_suffix(".json").exists():
                continue
            start = run.ckpt(f"{row}_round{r - 1}", seed) if r else run.ckpt(base, seed)
            ids = collect_behaviour(run, start, row if r else base, seed, r, load=False)
            jobs.append(RLRoundJob(str(start), str(run.ckpt(base, seed)),
                                   str(_behaviour_log(run, row, seed, r, base)), tuple(ids), str(stem),
                                   dataclasses.replace(run.cfg.rl, algo=algo, seed=seed * 100 + r),
                                   run.space.costly, run.space, {"row": row, "seed": seed, "round": r}))
        if jobs:
            if len(jobs) == 1:  # nothing to run beside it: in-process, with its progress bar
                train_rl_round(dataclasses.replace(jobs[0], progress=True))
            else:
                run.executor.map(train_rl_round, jobs, desc=f"rl round {r} ({len(jobs)} updates)")
    for algo, seed in pending:
        row = _rl_row(algo, base)
        model, meta = load_gate(run.ckpt(f"{row}_round{run.cfg.train.rounds - 1}", seed))
        save_gate(finals[(algo, seed)], model, run.space,
                  {**{k: meta[k] for k in ("train_stats", "rl") if k in meta}, "row": row, "seed": seed,
                   "rounds": run.cfg.train.rounds})
    return finals


def _rl_row(algo: str, base: str) -> str:
    return f"sft_{algo}" if base == "sft" else algo


def _row_keys(row: str) -> tuple[str, ...]:
    """The stage keys a learned row's gate was made under: SFT, RL after SFT (sft_<algo>), RL only (<algo>)."""
    return SFT_KEYS if row == "sft" else RL_ONLY_KEYS if row in RL_ALGOS else RL_KEYS


def _start_gate(run: Run, base: str, seed: int) -> Path:
    """The gate round 0 starts from: the seed's SFT gate, or an untrained gate of the seed (made here once, a
    stage of its own)."""
    stem = run.ckpt(base, seed)
    if base == "init":
        run.stages.claim(stem.name, INIT_KEYS, _checkpoint_files(stem))
        if not stem.with_suffix(".json").exists():
            save_gate(stem, _new_gate(run, seed), run.space, {"row": "init", "seed": seed})
    return stem


def _behaviour_log(run: Run, row: str, seed: int, round_idx: int, base: str = "sft") -> Path:
    """The behaviour log one (row, seed) trains on in ``round_idx``; round 0's is shared by every algorithm."""
    return run.out / "logs" / (f"{base}_seed{seed}_round0" if round_idx == 0 else f"{row}_seed{seed}_round{round_idx}")


def _checkpoint_files(stem: Path) -> list[Path]:
    return [stem.with_suffix(".json"), stem.with_suffix(".safetensors")]


def _last_round(run: Run, row: str, seed: int) -> int:
    """The highest RL round index with any output in the run folder (-1 when none)."""
    paths = [*run.models_dir.glob(f"{row}_round*_seed{seed}.*"), *(run.out / "logs").glob(f"{row}_seed{seed}_round*")]
    found = [int(p.name.split("_round")[1].split("_")[0]) for p in paths]
    return max(found, default=-1)


def train_sft_stages(run: Run, seeds: Sequence[int]) -> dict[int, Path]:
    """Stage 2 for every seed: each SFT gate is checked against this configuration first (refused, or under
    ``force`` retrained, when its record differs); the schedules are read or collected only if a gate must be
    trained. Returns the checkpoint stem per seed."""
    schedules = None
    stems = {}
    for seed in seeds:
        stem = stems[seed] = run.ckpt("sft", seed)
        run.stages.claim(stem.name, SFT_KEYS, _checkpoint_files(stem))
        if not stem.with_suffix(".json").exists():
            schedules = collect_schedules(run) if schedules is None else schedules
            train_sft_stage(run, schedules, seed)
    return stems


def train_all(run: Run) -> None:
    train_sft_stages(run, run.cfg.train.seeds)
    train_rl_stages(run, run.cfg.train.algos, run.cfg.train.seeds)
    if run.cfg.train.rl_only:
        train_rl_stages(run, run.cfg.train.rl_only, run.cfg.train.seeds, base="init")


def _policy_spec(run: Run, name: str, ratio: Sequence[float] | None) -> PolicySpec:
    if name in run.suite.extra_policies:
        return PolicySpec("extra", name)
    if name == "random_matched":
        return PolicySpec("fixed", name, {"ratio": list(ratio)} if ratio is not None else {})
    return PolicySpec("fixed", name)


ORACLE = "oracle"
_LEARNED_PRIMARY = ("sft_grpo", "sft_ppo", "sft")


def schedule_oracle(run: Run, episodes: Sequence[EpisodeRecord]) -> list[EpisodeRecord]:
    """The privileged per-scene oracle over fixed schedules: for each scene the episode with the best score,
    then the fewest costly actions, then the row name (one shot: the better branch, FAST on ties). Scenes come in
    the order they were first evaluated, as in every other row (so its means are summed in the same order)."""
    best: dict[str, EpisodeRecord] = {}

    def key(ep: EpisodeRecord):
        return (-ep.score, sum(f.action == run.space.costly for f in ep.frames), ep.policy)

    for ep in episodes:
        if ep.scene_id not in best or key(ep) < key(best[ep.scene_id]):
            best[ep.scene_id] = ep
    return list(best.values())


def slow_fallbacks(episodes: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """Result-row fields counting slow calls that failed (exception or timeout) and fell back to Cache within the
    reuse age, else Drop: ``slow_fallbacks`` (frames), ``slow_fallbacks_per_scene`` and ``slow_fallback_reasons``
    (count per reason: the exception's type, or "timeout"). Timeouts depend on wall time; the rest on seeds."""
    reasons: dict[str, int] = {}
    for ep in episodes:
        for f in ep.frames:
            if f.slow_error:
                kind = "timeout" if f.slow_error.startswith("timeout") else f.slow_error.split(":", 1)[0]
                reasons[kind] = reasons.get(kind, 0) + 1
    n = sum(reasons.values())
    return {"slow_fallbacks": n, "slow_fallbacks_per_scene": n / max(len(episodes), 1),
            "slow_fallback_reasons": dict(sorted(reasons.items()))}


def _row(name: str, episodes: Sequence[EpisodeRecord], run: Run, **kw) -> dict[str, Any]:
    return {**aggregate(name, episodes, run.action_names, run.space.costly, **kw), **slow_fallbacks(episodes)}


def evaluate(run: Run, *, split: str | None = None, policies: Sequence[str] | None = None,
             learned: Sequence[str] | None = None, planners: Sequence[str] | None = None,
             out_name: str = "results.json") -> dict[str, Any]:
    """Stage 4: every row on the evaluation split -> ``results.json`` (learned rows: mean ± std over seeds).

    ``planners`` adds one row per reference planner of the suite (run alone, with the policy ``never``).
    """
    e = run.cfg.eval
    split = split or e.split or run.suite.splits.test
    scenes = run.scenarios(split, e.max_per_type)
    make_task = functools.partial(run.task, runtime=e.runtime)  # every row under the evaluation's runtime
    if policies is None:  # the configured rows plus the suite's own (privileged) policies, e.g. an optimum
        policies = list(e.policies) + [p for p in run.suite.extra_policies if p not in e.policies]
    policies = list(policies)
    for name in policies:  # a misspelt row fails here, in one line, before any episode runs
        if name != ORACLE:
            check_policy_name(name, tuple(run.suite.extra_policies))
    learned = list(e.learned if learned is None else learned)
    planners = list(e.planners if planners is None else planners)
    rows: list[dict[str, Any]] = []
    matched_ratio: list[float] | None = None
    for name in planners:
        adapter = f"planner:{name}"
        _, privileged = make_adapter(run.ref.name, run.ref.options, adapter)
        tasks = [make_task(PolicySpec("fixed", "never"), sc, seed=0, rollout=0, adapter=adapter, save=name)
                 for sc in scenes]
        eps = run.run_cached(tasks, f"eval {name}")
        rows.append(_row(name, eps, run, privileged=privileged))
    for row in learned:
        stems = [(s, run.ckpt(row, s)) for s in run.cfg.train.seeds if run.ckpt(row, s).with_suffix(".json").exists()]
        if not stems:
            continue
        book = StageBook(run.models_dir.parent, stage_config(run.cfg, run.assets), defaults=_STAGE_DEFAULTS)
        for _, stem in stems:  # fail here, with the mismatch named, rather than inside a worker
            check_gate(run, stem)
            book.check(stem.name, _row_keys(row))
        tasks = [make_task(PolicySpec("learned", row, checkpoint=str(stem), allowed_actions=run.cfg.train.allowed_actions),
                          sc, seed=0, rollout=seed, save=row) for seed, stem in stems for sc in scenes]
        eps = run.run_cached(tasks, f"eval {row}")
        for ep, task in zip(eps, tasks):
            ep.meta["train_seed"] = task.rollout
        rows.append(_row(row, eps, run, learned=True))
        flag_collapse(rows[-1], split)
    primary = next((r for r in reversed(rows) if r["policy"] in _LEARNED_PRIMARY), None)
    if primary is not None:
        matched_ratio = [primary["action_ratio"][n] for n in run.action_names]
    schedule_eps: list[EpisodeRecord] = []
    skipped: dict[str, str] = {}
    # "always" and "every_1" are one schedule (the costly action every frame): evaluated once, the row twice
    # (unless each row's episodes are saved to its own folder)
    same_schedule = {"always": "every_1"}
    evaluated: dict[str, tuple[str, list[EpisodeRecord]]] = {}
    for name in policies:
        if name == ORACLE:
            continue
        if name == "random_matched" and matched_ratio is None:
            log.warning("random_matched skipped: no learned row to match")
            continue
        spec = _policy_spec(run, name, matched_ratio)
        n_seeds = e.random_seeds if name.startswith("random") else 1
        share = same_schedule.get(name, name) if spec.kind == "fixed" and not e.save_episodes else None
        if share in evaluated:
            log.info("eval %s: the schedule of row %r, its episodes reused", name, evaluated[share][0])
            eps = evaluated[share][1]
            rows.append(_row(name, eps, run))
            continue
        tasks = [make_task(spec, sc, seed=k, rollout=k, save=name) for k in range(n_seeds) for sc in scenes]
        try:
            eps = run.run_cached(tasks, f"eval {name}")
        except WorkerError as exc:
            if not isinstance(exc.__cause__, MissingSignal):
                raise
            # a trigger row this adapter cannot drive: left out of the table, named here and in the results' meta
            log.warning("eval: row %r skipped: %s", name, exc.__cause__)
            skipped[name] = str(exc.__cause__)
            continue
        for ep in eps:
            ep.meta["train_seed"] = ep.seed
        if share is not None:
            evaluated[share] = (name, eps)
        if spec.kind == "fixed" and not name.startswith("random"):
            schedule_eps.extend(eps)
        rows.append(_row(name, eps, run, privileged=spec.kind == "extra"))
    if ORACLE in policies:
        if not schedule_eps:
            raise ValueError("eval.policies: 'oracle' picks per scene the best fixed schedule row; list at least "
                             "one (e.g. always, never, every_5)")
        rows.append(_row(ORACLE, schedule_oracle(run, schedule_eps), run, privileged=True))
    order = {name: i for i, name in enumerate(planners + policies + learned)}
    rows.sort(key=lambda r: order.get(r["policy"], len(order)))
    meta = {"n_scenes": len(scenes), "train_seeds": list(run.cfg.train.seeds), "space": run.space.name,
            **({"skipped_rows": skipped} if skipped else {})}
    if e.note:
        meta["note"] = e.note
    if e.runtime is not None:
        meta["runtime"] = runtime_changes(e.runtime)
    results = {"benchmark": run.cfg.benchmark.name, "split": split, "rows": rows, "meta": meta}
    if not run.stages.records:  # an evaluation-only folder: its config is this one (a training folder's is its stages')
        run.save_config()
    write_results(run.out / out_name, run.cfg.benchmark.name, split, rows, meta)
    return results


def run_pipeline(cfg: PipelineConfig, out: str | Path, force: bool = False) -> dict[str, Any]:
    """The full pipeline: schedules -> SFT -> behaviour rollouts -> RL -> evaluation of every row."""
    run = Run(cfg, out, force=force)
    try:
        train_all(run)
        results = evaluate(run)
        for split in cfg.eval.also_splits:
            evaluate(run, split=split, out_name=f"results_{split}.json")
        return results
    finally:
        run.close()


def scores_by_row(results: dict[str, Any]) -> dict[str, float]:
    return {r["policy"]: r["score"] for r in results["rows"]}
