"""Training of the fast planner: imitation of the ``expert`` (stage i), on-policy aggregation, slow guidance (iii).

Data: for each training scene the privileged ``expert`` labels every ``stride``-th frame with its 8 s plan
(ego frame, 0.5 s steps); the slow planner's latent for the same frame is stored beside it (it only reads the
non-privileged observation). Round 0 drives with the expert; each aggregation round (``dagger_rounds``) drives
with the current (stage-i, unguided) fast planner and labels the states it visits, so the planner learns to
recover from its own drift (DAgger).

Training: winner-takes-all over the modes (smooth-L1 on the mode closest to the expert plan + cross-entropy
of the mode scores towards it). Stage (i) uses the null guidance only (its weights are cached beside the data,
keyed by its settings). Stage (iii) fine-tunes with the slow planner frozen; the target stays the expert. Per
sample the guidance is the latent of the same frame (fresh), of an earlier frame of the same episode (stale), the
episode's first latent (what First-then-Cache replays) or the null vector, so the planner learns how much a
fresh or cached latent is worth; the guided decoding includes the guided mode (a residual on the slow plan, see
``fast_model``) and the score head learns when to pick it. The unguided decoding is trained on every sample too
(``null_weight``: guidance dropout in full), so the planner without guidance stays a planner of its own.

Datasets are cached per generator version under ``$ASSCG_CACHE/nuplan_like/fastslow_data/<GENERATOR_VERSION>/``,
so a generator bump regenerates them. Run::

    python -m asscg.adapters.nuplan_like.fastslow.training [--config configs/nuplan_like/fast_planner.yaml] \
        [key=value ...]
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from asscg.core.checkpoint import load_checkpoint, read_checkpoint_meta
from asscg.core.config import load_config
from asscg.core.executor import EXECUTORS, Executor, make_executor
from asscg.core.io import atomic_write_npz
from asscg.core.policies import make_policy
from asscg.core.protocols import Scenario
from asscg.core.stepper import EpisodeStepper, run_stepper

from ..benchmark import NuplanLikeBenchmark
from ..manifests import SPLIT_SEED_BASE, ManifestError, seeds_split
from ..paths import cache_root
from ..planners.base import PlannerAdapter
from ..planners.expert import ExpertPlanner
from ..world.scenarios import GENERATOR_VERSION
from . import features as fx
from .adapter import DEFAULT_WEIGHTS, OUT_SCALE, FastSlowAdapter, model_meta, route_frame_target, save_fast_planner
from .mode_selection import SELECTIONS
from .fast_model import FastPlanner, FastPlannerConfig, slow_plan_anchor, to_torch
from .slow_planner import GUIDANCE_DIM, DeliberativePlanner, encode_decision

log = logging.getLogger("asscg")


@dataclass
class FastTrainConfig:
    """Fast-planner training (``configs/nuplan_like/fast_planner.yaml``).

    Attributes:
        split: scenes to learn from; max_per_type: first N scenes of each type.
        stride: label every stride-th frame [frames]; dagger_rounds: on-policy aggregation rounds.
        epochs_i / epochs_iii: epochs of stage (i) (null guidance) and stage (iii) (with slow guidance).
        p_fresh / p_stale / p_first: guidance mix in stage (iii): fresh, stale (up to max_stale frames old),
        the episode's first latent (as First-then-Cache replays it); the rest is null.
        null_weight: stage (iii) also trains the unguided decoding on the guided samples with this weight;
        base_lr_mult_iii: learning-rate factor of the pre-trained (non-injection) weights in stage (iii).
        slow_budget: the slow planner's budget used for the labels' latents; the checkpoint records it and the
        adapter then queries a slow planner of that budget by default.
        feature_version: which agents and lanes the planner reads (``features.FEATURE_SPECS``); part of the
        labels' cache key.
        age_input: the planner reads each latent's age (``FastPlannerConfig.age_input``); stage (iii) feeds the
        true age of every fresh / stale / first latent; age_gate adds the learned trust w(age)
        (``FastPlannerConfig.age_gate``).
        guided_dagger_every: after stage (iii), one aggregation round per entry: the guided planner drives every
        training scene querying every K frames (150 = First-then-Cache), the expert labels the states it reaches,
        and stage (iii) continues for ``epochs_iii // 2`` epochs on all data. Empty = none.
        mode_selection: how the planner picks among its modes when it drives the aggregation rounds and, recorded
        in the checkpoint, when it is evaluated (``"learned"`` | ``"safe"``, see ``mode_selection.py``).
        drive_with: the selection the checkpoint records for evaluation when it differs from the one that drove
            the aggregation rounds (``None``: ``mode_selection``); it changes no weight, so no cache key reads it.
        out: checkpoint stem; seed: torch / sampling seed.
        executor / workers: where the scenes are labelled (``serial``, ``local`` process pool, ``ray``); each
        scene is cached on its own, so an interrupted collection resumes.
        threads: torch threads of the training stages (2 on a 2-core machine: stage (i) 0.78 instead of 1.30 ms
            per sample and epoch); the weights depend on it (summation order), so it keys the cached stage (i).
    """

    split: str = "train"
    max_per_type: int = 4
    stride: int = 2
    dagger_rounds: int = 1
    epochs_i: int = 30
    epochs_iii: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    p_fresh: float = 0.55
    p_stale: float = 0.25
    p_first: float = 0.0
    max_stale: int = 20
    slow_budget: int = 8
    feature_version: int = 2
    injection_lr_mult: float = 3.0
    base_lr_mult_iii: float = 0.3
    null_weight: float = 1.0
    d_model: int = 64
    age_input: bool = False
    age_gate: bool = False
    guided_dagger_every: tuple[int, ...] = ()
    mode_selection: str = "learned"
    drive_with: str | None = None
    seed: int = 0
    out: str = str(DEFAULT_WEIGHTS)
    executor: str = "local"
    workers: int | None = None
    threads: int = 1

    def __post_init__(self):
        fx.feature_spec(self.feature_version)
        if self.executor not in EXECUTORS:
            raise ValueError(f"FastTrainConfig.executor must be one of {EXECUTORS}, got {self.executor!r}")
        if self.threads < 1:
            raise ValueError(f"FastTrainConfig.threads must be >= 1, got {self.threads}")
        if self.mode_selection not in SELECTIONS:
            raise ValueError(f"FastTrainConfig.mode_selection must be one of {SELECTIONS}, got "
                             f"{self.mode_selection!r}")
        if self.drive_with is not None and self.drive_with not in SELECTIONS:
            raise ValueError(f"FastTrainConfig.drive_with must be None or one of {SELECTIONS}, got "
                             f"{self.drive_with!r}")


# -- data -------------------------------------------------------------------------------------------------------

def _target(obs, traj) -> np.ndarray:
    """The expert plan in the fast planner's output frame: [16, 3] route-frame (s, d, heading offset), scaled."""
    return route_frame_target(obs, traj.xy[5::5][:16], traj.heading[5::5][:16])


class _FrameExpert:
    """The privileged expert, planning at most once per frame. It keeps state between calls, so the plan that
    labels a frame must also be the one that drives it (``driver=None``): a second call would change the data."""

    name = "expert"
    privileged = True

    def __init__(self):
        self.expert = ExpertPlanner()
        self._plan: tuple[int, object] | None = None

    def reset(self, scenario) -> None:
        self.expert.reset(scenario)
        self._plan = None

    def plan(self, priv):
        frame = int(priv.observation.frame)
        if self._plan is None or self._plan[0] != frame:
            self._plan = (frame, self.expert.plan(priv))
        return self._plan[1]


class _FramePrivileged:
    """``bench.privileged_state()``, built once per frame: the labeller and the expert-driven adapter both ask for
    it (a pure function of the world's current frame; the expert only reads it)."""

    def __init__(self, bench: NuplanLikeBenchmark):
        self.bench = bench
        self._last = None

    def __call__(self):
        world = self.bench.world
        if world is None:
            return self.bench.privileged_state()  # raises: no episode yet
        last = self._last
        if last is not None and last[0] is world and last[1] == len(world.snapshots):
            return last[2]
        priv = self.bench.privileged_state()
        self._last = (world, len(world.snapshots), priv)
        return priv


class _Labeller:
    """The driving schedule ``base`` with the labels of every ``stride``-th frame taken where it decides (after the
    stepper's ``observe``, before the frame's slow call and fast plan): the observation's features, the expert's
    plan in the output frame, and the latent of a separate slow planner ``slow`` on the same observation."""

    learned = False
    privileged = False

    def __init__(self, base, stepper: EpisodeStepper, expert: _FrameExpert, slow: DeliberativePlanner, stride: int,
                 privileged=None, spec: fx.FeatureSpec = fx.FEATURE_SPECS[1]):
        self.base, self.stepper, self.expert, self.slow, self.stride = base, stepper, expert, slow, int(stride)
        self.spec = spec
        self.privileged_state = privileged or stepper.benchmark.privileged_state
        self.name = base.name
        self.feats: list[dict] = []
        self.targets: list[np.ndarray] = []
        self.latents: list[np.ndarray] = []
        self.frames: list[int] = []

    def reset(self, context) -> None:
        self.expert.reset(context.scenario)
        self.base.reset(context)

    def act(self, inp):
        obs = self.stepper.obs
        traj = self.expert.plan(self.privileged_state())  # every frame: the expert keeps state
        if inp.frame % self.stride == 0:
            self.feats.append(fx.featurize(obs, self.spec))
            self.targets.append(_target(obs, traj))
            self.latents.append(encode_decision(self.slow.plan(obs), obs))
            self.frames.append(inp.frame)
        return self.base.act(inp)


def collect_scene(bench: NuplanLikeBenchmark, scenario: Scenario, stride: int, slow: DeliberativePlanner,
                  driver: FastSlowAdapter | None = None, query_every: int | None = None,
                  spec: fx.FeatureSpec = fx.FEATURE_SPECS[1]) -> dict[str, np.ndarray]:
    """Label one episode (features of ``spec``); ``driver`` None drives with the expert, else with the fast planner
    -- alone (``never``), or with ``query_every`` guided by a slow query every that many frames, cached in between
    (``every_K``: the buffer hands the cached latent to the planner with its age), so the labels cover the states
    that schedules with stale guidance reach. The episode runs through the core's frame step (``EpisodeStepper``)."""
    expert = _FrameExpert()
    privileged = _FramePrivileged(bench)
    adapter = driver if driver is not None else PlannerAdapter(expert, privileged_source=privileged)
    # alone in stage (i) (its guidance path is not trained yet), else guided
    schedule = f"every_{int(query_every)}" if driver is not None and query_every else "never"
    stepper = EpisodeStepper(bench, adapter, scenario, policy_name=schedule).start()
    labels = _Labeller(make_policy(schedule), stepper, expert, slow, stride, privileged, spec)
    run_stepper(stepper, labels)
    if stepper.failure:  # the world or the planner raised (a cut-short episode only scores as incomplete)
        raise RuntimeError(f"fast_train: the episode of {scenario.scene_id} failed: {stepper.failure}")
    data = fx.stack_features(labels.feats)
    data.update(target=np.stack(labels.targets), latent=np.stack(labels.latents),
                frame=np.asarray(labels.frames, np.int32))
    return data


def _dataset_path(tag: str) -> Path:
    return cache_root() / "nuplan_like" / "fastslow_data" / GENERATOR_VERSION / f"{tag}.npz"


def split_scenes(split: str, max_per_type: int | None, options: "NuplanLikeConfig | None" = None) -> list[Scenario]:
    """The scenes of a split from its manifest; ``train`` / ``val`` fall back to the same seeds generated from the
    split's seed base while a manifest is being rebuilt for a new generator version (it lists exactly those).
    ``options``: the benchmark's options (e.g. ``manifest_dir``); ``max_per_type`` overrides theirs when given."""
    over = {} if max_per_type is None and options is not None else {"max_per_type": max_per_type}
    bench = NuplanLikeBenchmark(options, **over)
    max_per_type = bench.config.max_per_type
    try:
        return list(bench.scenarios(split))
    except ManifestError as exc:
        if split not in ("train", "val") or not max_per_type:
            raise
        log.warning("%s; using seeds %d.. of every type instead", exc, SPLIT_SEED_BASE[split])
        return seeds_split(max_per_type, SPLIT_SEED_BASE[split], split=split)


@dataclass(frozen=True)
class SceneJob:
    """One training scene to label (a picklable executor item).

    Attributes:
        scenario: the scene; stride: label every stride-th frame [frames]; slow_budget: the labels' slow planner.
        driver: checkpoint stem of the fast planner that drives, or None for the expert.
        query_every: with a driver, its slow-query stride [frames] (None: unguided).
        path: the scene's ``.npz`` (written atomically; a job whose file exists is skipped).
        feature_version: the features stored (``features.FEATURE_SPECS``).
        mode_selection: how the driving planner picks among its modes.
    """

    scenario: Scenario
    stride: int
    slow_budget: int
    driver: str | None
    query_every: int | None
    path: str
    feature_version: int = 1
    mode_selection: str = "learned"


@lru_cache(maxsize=2)
def _driver(stem: str, slow_budget: int, mode_selection: str) -> FastSlowAdapter:
    return FastSlowAdapter(weights=stem, slow_budget=slow_budget, mode_selection=mode_selection)


def collect_job(job: SceneJob) -> str:
    """Label one scene into ``job.path`` unless it is there (the unit of resume)."""
    path = Path(job.path)
    if not path.is_file():
        driver = _driver(job.driver, job.slow_budget, job.mode_selection) if job.driver else None
        data = collect_scene(NuplanLikeBenchmark(), job.scenario, job.stride, DeliberativePlanner(budget=job.slow_budget),
                             driver, job.query_every, fx.feature_spec(job.feature_version))
        atomic_write_npz(path, data)
    return job.path


def _scene_file(scene_id: str) -> str:
    return scene_id.replace("/", "__") + ".npz"


def collect(cfg: FastTrainConfig, round_idx: int, driver: FastSlowAdapter | None,
            query_every: int | None = None, executor: Executor | None = None,
            record: list | None = None) -> dict[str, np.ndarray]:
    """One round over the training scenes: one cached file per scene, so an interrupted round resumes and rounds
    driven by the expert are shared by every training scale and seed (the expert's episode does not depend on
    them). The folder is keyed by what changes a scene's labels: stride, slow budget, label target, feature
    version, the driving planner's weights and its query stride. ``record``: a list that gets one dict for this
    round (scenes, how many were labelled now and in how many seconds of wall time, samples, folder)."""
    scenes = split_scenes(cfg.split, cfg.max_per_type)
    key = {"stride": cfg.stride, "budget": cfg.slow_budget, "target": "route_frame_v1",
           **({"query_every": query_every} if query_every else {}),
           # version 1 left out: the folders labelled before feature versions existed keep their names
           **({"features": cfg.feature_version} if cfg.feature_version != 1 else {})}
    stem = None
    if driver is not None:
        # an unguided driver never uses its guidance path, so those weights do not key its data
        if driver.mode_selection != "learned":  # folders labelled before the selection existed keep their names
            key["mode_selection"] = driver.mode_selection
        key["driver"] = hashlib.sha256(b"".join(p.detach().numpy().tobytes() for n, p in driver.model.named_parameters()
                                                if query_every or not n.startswith("guided_"))).hexdigest()[:10]
        stem = _dataset_path(f"drivers/{key['driver']}_{'g' if query_every else 'u'}").with_suffix("")
        if not stem.with_suffix(".json").is_file():
            save_fast_planner(stem, driver.model, {"driver_of": key})
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    folder = _dataset_path(f"scenes/{'expert' if driver is None else 'fast'}_{digest}").with_suffix("")
    jobs = [SceneJob(sc, cfg.stride, cfg.slow_budget, None if stem is None else str(stem), query_every,
                     str(folder / _scene_file(sc.scene_id)), cfg.feature_version,
                     "learned" if driver is None else driver.mode_selection) for sc in scenes]
    todo = [j for j in jobs if not Path(j.path).is_file()]
    t0 = time.time()
    if todo:
        own = executor is None
        executor = executor or make_executor(cfg.executor, cfg.workers)
        try:
            executor.map(collect_job, todo, desc=f"fast_train round {round_idx}")
        finally:
            if own:
                executor.close()
    log.info("fast_train: round %d: %d scenes (%d labelled now in %.0f s) in %s", round_idx, len(jobs), len(todo),
             time.time() - t0, folder)
    parts = []
    for i, job in enumerate(jobs):
        with np.load(job.path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        d["episode"] = np.full(len(d["frame"]), i + 1000 * round_idx, np.int32)
        parts.append(d)
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if record is not None:
        record.append({"round": round_idx, "scenes": len(jobs), "labelled_now": len(todo),
                       "labelled_wall_s": round(time.time() - t0, 1), "samples": int(len(data["frame"])),
                       "bytes": int(sum(Path(j.path).stat().st_size for j in jobs)), "folder": folder.name})
    return data


# -- training ---------------------------------------------------------------------------------------------------

def wta_loss(traj: torch.Tensor, logits: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Winner-takes-all: ([B] regression of the closest mode, [B] CE of the scores towards it)."""
    ade = (traj[..., :2] - target[:, None, :, :2]).norm(dim=-1).mean(-1)  # [B, M] (scaled s, d)
    best = ade.argmin(1)
    chosen = traj[torch.arange(traj.shape[0]), best]
    reg = F.smooth_l1_loss(chosen, target, reduction="none", beta=0.05).mean((-1, -2))
    return reg, F.cross_entropy(logits, best, reduction="none")


def _guidance_batch(data, idx, rng, p_fresh, p_stale, max_stale_samples, p_first=0.0):
    """Per sample: the fresh latent (``p_fresh``), a stale one 1 .. ``max_stale_samples`` labels back in the same
    episode (``p_stale``), the episode's first latent (``p_first``: what First-then-Cache replays) or null.

    Returns (latents [B, G], null mask [B], ages [B] frames since each latent's query)."""
    lat = data["latent"]
    ep = data["episode"]
    frame = data["frame"]
    g = lat[idx].copy()
    src = np.array(idx)
    u = rng.random(len(idx))
    stale = (u >= p_fresh) & (u < p_fresh + p_stale)
    for j in np.flatnonzero(stale):
        back = int(rng.integers(1, max_stale_samples + 1))
        k = max(idx[j] - back, 0)
        while ep[k] != ep[idx[j]]:
            k += 1
        g[j] = lat[k]
        src[j] = k
    first = (u >= p_fresh + p_stale) & (u < p_fresh + p_stale + p_first)
    for j in np.flatnonzero(first):
        k = idx[j]
        while k > 0 and ep[k - 1] == ep[idx[j]]:
            k -= 1
        g[j] = lat[k]
        src[j] = k
    null = u >= p_fresh + p_stale + p_first
    return g, null, (frame[idx] - frame[src]).astype(np.float32)


def _is_injection(name: str) -> bool:
    return name.startswith(("guidance_adapter", "guided_", "age_gate")) or any(f".{k}." in f".{name}" for k in ("wq", "wk", "wv")) \
        or name.endswith(".gate")


def train_stage(model: FastPlanner, data: dict, cfg: FastTrainConfig, *, guided: bool, epochs: int) -> list[float]:
    rng = np.random.default_rng(cfg.seed + (1 if guided else 0))
    named = list(model.named_parameters())
    inj = [p for n, p in named if _is_injection(n)]
    rest = [p for n, p in named if not _is_injection(n)]
    # stage (iii): the injection layers (adapter, Wq/Wk/Wv, gates) learn faster than the pre-trained planner
    lrs = [cfg.lr * (cfg.injection_lr_mult if guided else 1.0), cfg.lr * (cfg.base_lr_mult_iii if guided else 1.0)]
    opt = torch.optim.AdamW([{"params": inj, "lr": lrs[0]}, {"params": rest, "lr": lrs[1]}],
                            weight_decay=cfg.weight_decay)
    n = len(data["target"])
    if n < cfg.batch_size:
        raise ValueError(f"fast_train: {n} samples are fewer than one batch (batch_size {cfg.batch_size}): "
                         "label more scenes or lower batch_size")
    steps = epochs * (n // cfg.batch_size)
    # at least 20 scheduled steps: below that OneCycleLR's 10 % warm-up is under one step and it divides by zero
    # (a short run then ends early in the schedule; every run of 20 steps or more is unchanged)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lrs, total_steps=max(steps, 20), pct_start=0.1)
    feats = {k: torch.as_tensor(data[k]) for k in fx.FEATURE_KEYS}
    target = torch.as_tensor(data["target"])
    max_stale = max(1, cfg.max_stale // cfg.stride)
    losses = []
    model.train()
    step = 0
    for epoch in range(epochs):
        perm = rng.permutation(n)
        tot = 0.0
        for b in range(n // cfg.batch_size):
            idx = perm[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            f = {k: v[idx] for k, v in feats.items()}
            if guided:
                g, null, age = _guidance_batch(data, idx, rng, cfg.p_fresh, cfg.p_stale, max_stale, cfg.p_first)
                g = torch.as_tensor(g)
                null_t = torch.as_tensor(null)
                tokens, mask = model.encoder(f)
                traj_g, logit_g = model.decode(tokens, mask, g, torch.as_tensor(age))
                traj_n, logit_n = model.decode(tokens, mask, None)
                extra = traj_g.shape[1] - traj_n.shape[1]
                if extra:  # the guided mode does not exist without guidance: never the winner, probability 0
                    traj_n = torch.cat([traj_n, traj_n.new_full((traj_n.shape[0], extra) + traj_n.shape[2:], 1e3)], 1)
                    logit_n = torch.cat([logit_n, logit_n.new_full((logit_n.shape[0], extra), -1e9)], 1)
                traj = torch.where(null_t[:, None, None, None], traj_n, traj_g)
                logits = torch.where(null_t[:, None], logit_n, logit_g)
                reg, cls = wta_loss(traj, logits, target[idx])
                # guidance dropout in full: the unguided planner keeps imitating the expert on every sample, so
                # the guided decoding does not drift it (Never stays what stage (i) made it)
                reg_n, cls_n = wta_loss(traj_n[:, :model.cfg.n_modes], logit_n[:, :model.cfg.n_modes], target[idx])
                keep = (~null_t).float()
                loss = (reg + 0.1 * cls).mean() + cfg.null_weight * ((reg_n + 0.1 * cls_n) * keep).sum() / \
                    keep.sum().clamp(min=1.0)
            else:
                traj, logits = model(f, None)
                reg, cls = wta_loss(traj, logits, target[idx])
                loss = (reg + 0.1 * cls).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            if step < steps:
                sched.step()
            step += 1
            tot += float(loss.detach())
        losses.append(tot / max(1, n // cfg.batch_size))
        if epoch % 5 == 0 or epoch == epochs - 1:
            log.info("fast_train: %s epoch %d loss %.4f", "stage iii" if guided else "stage i", epoch, losses[-1])
    model.eval()
    return losses


def first_latents(data: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per sample the first latent of its episode (what First-then-Cache would still hold) and its age [frames]."""
    ep = data["episode"]
    start = np.r_[0, np.flatnonzero(np.diff(ep) != 0) + 1]
    owner = np.searchsorted(start, np.arange(len(ep)), side="right") - 1
    return data["latent"][start[owner]], (data["frame"] - data["frame"][start[owner]]).astype(np.float32)


def offline_ade(model: FastPlanner, data: dict, guided: bool, latent: np.ndarray | None = None,
                age: np.ndarray | None = None) -> float:
    """Mean (along-route, lateral) displacement [m] of the top-scored mode to the expert plan (8 s); ``latent``
    (default: the fresh ones) with its ``age`` [frames] (default 0)."""
    with torch.no_grad():
        f = to_torch({k: data[k] for k in fx.FEATURE_KEYS})
        g = torch.as_tensor(data["latent"] if latent is None else latent) if guided else None
        traj, logits = model(f, g, None if age is None else torch.as_tensor(age))
        best = traj[torch.arange(len(traj)), logits.argmax(1)]
        err = ((best[..., :2] - torch.as_tensor(data["target"])[..., :2]) * torch.tensor(OUT_SCALE)).norm(dim=-1).mean()
    return float(err)


def anchor_ade(data: dict) -> float:
    """The slow plan alone (read back from its fresh latent) against the expert plan [m], for reference."""
    a = slow_plan_anchor(torch.as_tensor(data["latent"]))
    return float(((a[..., :2] - torch.as_tensor(data["target"])[..., :2]) * torch.tensor(OUT_SCALE)).norm(dim=-1)
                 .mean())


def _round_model(stem_i: Path, r: int, like: FastPlanner) -> FastPlanner:
    """The cached stage-(i) planner that drove aggregation round ``r`` (its weights key that round's data)."""
    m = FastPlanner(like.cfg)
    load_checkpoint(f"{stem_i}_before_r{r}", m, model_meta(like.cfg))
    return m.eval()


def _replay_rounds(cfg: FastTrainConfig, stem_i: Path, like: FastPlanner, last: int, data: dict,
                   record: list) -> dict:
    """``data`` + aggregation rounds 1..``last``, each driven by the planner saved before it (its labels are on
    disk, keyed by those weights, so nothing is labelled again unless a scene file is missing)."""
    for r in range(1, last + 1):
        driver = FastSlowAdapter(model=_round_model(stem_i, r, like), slow_budget=cfg.slow_budget,
                                 mode_selection=cfg.mode_selection)
        new = collect(cfg, r, driver, record=record)
        data = {k: np.concatenate([data[k], new[k]]) for k in data}
    return data


def _resume_round(stem_i: Path, key_i: dict, rounds: int) -> int:
    """The last aggregation round whose driving planner an earlier run of these stage-(i) settings saved (0: none),
    so a run killed during an aggregation round resumes there instead of training stage (i) again."""
    for r in range(rounds, 0, -1):
        try:
            if read_checkpoint_meta(f"{stem_i}_before_r{r}").get("stage_i_key") == key_i:
                return r
        except FileNotFoundError:
            continue
    return 0


def with_age_input(model: FastPlanner, age_gate: bool = False) -> FastPlanner:
    """The same planner with ``age_input`` (and ``age_gate``): every weight copied, the adapter's new age column
    zero (so at the start of stage (iii) it reads a latent exactly as before; the age gate starts near 1). Stage (i)
    never uses the guidance path, so its weights and cache do not depend on the age input."""
    aged = FastPlanner(replace(model.cfg, age_input=True, age_gate=age_gate))
    state = model.state_dict()
    w = state["guidance_adapter.0.weight"]
    state["guidance_adapter.0.weight"] = torch.cat([w, torch.zeros(w.shape[0], 1)], 1)
    if age_gate:
        state["age_gate"] = aged.age_gate.detach().clone()
    aged.load_state_dict(state)
    return aged


def train(cfg: FastTrainConfig) -> Path:
    """Train the fast planner of ``cfg`` (stage (i) + aggregation rounds, stage (iii)); returns the checkpoint stem.
    Runs with ``cfg.threads`` torch threads and restores the caller's count afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        return _train(cfg)
    finally:
        torch.set_num_threads(before)


def _train(cfg: FastTrainConfig) -> Path:
    torch.manual_seed(cfg.seed)
    model = FastPlanner(FastPlannerConfig(d_model=cfg.d_model, guidance_dim=GUIDANCE_DIM,
                                          feature_version=cfg.feature_version))
    rounds: list[dict] = []
    data = collect(cfg, 0, None, record=rounds)
    history = {}
    t0 = time.time()
    # stage (i) + aggregation depend only on these settings: cached, so a stage-(iii) change retrains in minutes
    key_i = {k: getattr(cfg, k) for k in ("split", "max_per_type", "stride", "dagger_rounds", "epochs_i",
                                          "batch_size", "lr", "weight_decay", "slow_budget", "d_model", "seed")}
    if cfg.feature_version != 1:
        key_i["feature_version"] = cfg.feature_version
    if cfg.mode_selection != "learned":  # the aggregation rounds are driven with it
        key_i["mode_selection"] = cfg.mode_selection
    if cfg.threads != 1:  # stage (i) caches made before the option existed used one thread
        key_i["threads"] = cfg.threads
    stem_i = _dataset_path("stage_i_" + hashlib.sha256(json.dumps(key_i, sort_keys=True).encode()).hexdigest()[:12]
                           ).with_suffix("")
    cached_i = None
    try:
        meta_i = read_checkpoint_meta(stem_i)
        if meta_i.get("stage_i_key") == key_i:
            cached_i = meta_i
    except FileNotFoundError:
        pass
    if cached_i is not None:
        load_checkpoint(stem_i, model, model_meta(model.cfg))
        data = _replay_rounds(cfg, stem_i, model, cfg.dagger_rounds, data, rounds)
        history.update({k: [v] for k, v in cached_i.get("stage_i_history", {}).items()})
        log.info("fast_train: stage (i) weights from %s", stem_i)
    else:
        start = _resume_round(stem_i, key_i, cfg.dagger_rounds)
        if start:  # an interrupted run: the planner that drives round `start` is on disk, the rounds before it too
            meta_r = load_checkpoint(f"{stem_i}_before_r{start}", model, model_meta(model.cfg))
            history.update({k: [v] for k, v in meta_r.get("stage_i_history", {}).items()})
            data = _replay_rounds(cfg, stem_i, model, start - 1, data, rounds)
            log.info("fast_train: stage (i) resumes at aggregation round %d from %s_before_r%d", start, stem_i, start)
        else:
            history["stage_i_r0"] = train_stage(model, data, cfg, guided=False, epochs=cfg.epochs_i)
        for r in range(max(start, 1), cfg.dagger_rounds + 1):
            if r != start:
                save_fast_planner(f"{stem_i}_before_r{r}", model,
                                  {"stage_i_key": key_i, "stage_i_history": {k: v[-1] for k, v in history.items()}})
            driver = FastSlowAdapter(model=model, slow_budget=cfg.slow_budget, mode_selection=cfg.mode_selection)
            new = collect(cfg, r, driver, record=rounds)
            data = {k: np.concatenate([data[k], new[k]]) for k in data}
            history[f"stage_i_r{r}"] = train_stage(model, data, cfg, guided=False, epochs=max(5, cfg.epochs_i // 2))
        save_fast_planner(stem_i, model, {"stage_i_key": key_i, "stage_i_history": {k: v[-1] for k, v in
                                                                                    history.items()}})
    if cfg.age_input:
        model = with_age_input(model, cfg.age_gate)
    history["stage_iii"] = train_stage(model, data, cfg, guided=True, epochs=cfg.epochs_iii)
    if cfg.guided_dagger_every:
        driver = FastSlowAdapter(model=copy.deepcopy(model).eval(), slow_budget=cfg.slow_budget,
                                 mode_selection=cfg.mode_selection)
        for j, k in enumerate(cfg.guided_dagger_every):
            new = collect(cfg, 100 + j, driver, query_every=int(k), record=rounds)
            data = {key: np.concatenate([data[key], new[key]]) for key in data}
        history["stage_iii_dagger"] = train_stage(model, data, cfg, guided=True, epochs=max(5, cfg.epochs_iii // 2))
    stats = {"samples": int(len(data["target"])), "ade_null_m": offline_ade(model, data, False),
             "ade_guided_m": offline_ade(model, data, True), "ade_slow_plan_m": anchor_ade(data),
             "ade_first_latent_m": offline_ade(model, data, True, *first_latents(data)),
             "train_s": round(time.time() - t0, 1), "rounds": rounds}
    log.info("fast_train: %s", stats)
    path = save_fast_planner(cfg.out, model, {"generator_version": GENERATOR_VERSION, "train_config": asdict(cfg),
                                              "mode_selection": cfg.drive_with or cfg.mode_selection,
                                              "train_stats": stats,
                                              "final_losses": {k: v[-1] for k, v in history.items()}})
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train the nuplan_like fast planner (imitation + slow guidance).")
    ap.add_argument("--config", default=None)
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = load_config(FastTrainConfig, args.config, args.overrides)
    print(f"wrote {train(cfg)}")


if __name__ == "__main__":
    main()
