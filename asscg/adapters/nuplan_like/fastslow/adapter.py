"""``FastSlowAdapter``: the AsyncDriver-style fast-slow planner of ``nuplan_like`` (the suite's default adapter).

* ``encode(obs)``: :func:`~asscg.adapters.nuplan_like.fastslow.features.featurize` (40 m view) -> the
  :class:`~asscg.adapters.nuplan_like.fastslow.fast_model.VectorEncoder` -> ``SceneTokens`` [N_TOKENS, d_model] + mask.
  Observations with NaN/inf raise ``ContractError`` naming the field (the runner records the episode as failed).
* ``cues``: the gate's extra inputs, off by default (the paper's gate reads temporal context, buffer similarity
  and elapsed time; ``cues=("difficulty", "uncertainty")`` is its confidence ablation). The scalars are also
  offered as signals for the hand-designed rows: ``difficulty`` (agents within 20 m of the ego and non-green
  lights in the fast view; always) and ``uncertainty`` (normalised entropy of the unguided fast planner's mode
  probabilities at this frame; one more decoder pass, so only with ``signals=("difficulty", "uncertainty")`` or
  as a cue); both in [0, 1] and pure functions of the frame.
* ``query_slow``: the :class:`~asscg.adapters.nuplan_like.fastslow.slow_planner.DeliberativePlanner` -> ``Guidance``
  (latent [32], intent, measured compute time, and the decision itself as the payload). If it raises, the core
  falls back to CACHE (within the reuse age) or DROP and records the error; the control loop never stops.
* ``plan_fast``: the decoder with the guidance latent injected (``None`` = the null vector: the injection path
  is skipped); with a latent the decoder adds the guided mode (a residual on the slow plan the latent encodes,
  see ``fast_model``); the best-scored of the modes (progress along the route and lateral offset per 0.5 s, see
  ``route_frame_trajectory``) is returned as an 8 s :class:`Trajectory`. A latent of the wrong
  size or with NaN raises ``ContractError``.

Weights: ``configs/nuplan_like/weights/fast_planner.safetensors`` + ``.json`` (see ``docs/nuplan_like_fastslow.md``;
retrain with ``python -m asscg.adapters.nuplan_like.fastslow.training``).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import torch

from asscg.core.checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint
from asscg.core.protocols import BufferedGuidance, ContractError, GateCues, Guidance, Scenario, SceneTokens

from ..paths import CONFIG_DIR
from ..world.observation import Observation, project
from ..world.trajectory import Trajectory
from . import features as fx
from .fast_model import N_STEPS, STEP_S, FastPlanner, FastPlannerConfig, batch_one
from .mode_selection import SELECTIONS, SafetyCheck, candidate_modes, select_safe
from .slow_planner import GUIDANCE_DIM, DeliberativePlanner, SlowPlannerTimer, encode_decision

ADAPTER_NAME = "nuplan_like_fastslow"
MODEL_KIND = "nuplan_like_fast_planner"
DEFAULT_WEIGHTS = CONFIG_DIR / "weights" / "fast_planner"
TRAIN_COMMAND = "python -m asscg.adapters.nuplan_like.fastslow.training"
FRAME_S = 0.1  # simulation step [s]
DEFAULT_SLOW_BUDGET = 2
"""The slow planner's budget for a planner whose weights do not name the one they were trained with."""
DEFAULT_MODE_SELECTION = "learned"
"""The mode selection of a planner whose weights do not name one (all weights trained before it existed)."""


def model_meta(cfg: FastPlannerConfig) -> dict[str, Any]:
    """What a checkpoint must match to be loaded into a model built from ``cfg``."""
    return {"model": MODEL_KIND, "planner_config": cfg.to_dict(), "guidance_dim": GUIDANCE_DIM,
            "feature_dims": {"ego": fx.EGO_DIM, "agent": fx.AGENT_DIM, "lane": fx.LANE_DIM, "route": fx.ROUTE_DIM,
                             "light": fx.LIGHT_DIM, "tokens": cfg.features.n_tokens}}


def save_fast_planner(stem: str | Path, model: FastPlanner, extra: dict | None = None) -> Path:
    return save_checkpoint(stem, model, {**model_meta(model.cfg), **(extra or {})})


def load_fast_planner(stem: str | Path = DEFAULT_WEIGHTS) -> tuple[FastPlanner, dict]:
    """Build the planner its checkpoint describes and load it (refuses mismatched architectures/features)."""
    stem = Path(stem)
    try:
        meta = read_checkpoint_meta(stem)
    except FileNotFoundError:
        raise FileNotFoundError(f"no fast-planner weights at {stem}.safetensors/.json; train them with "
                                f"`{TRAIN_COMMAND}` (see docs/nuplan_like_fastslow.md)") from None
    cfg = FastPlannerConfig(**meta.get("planner_config", {}))
    model = FastPlanner(cfg)
    load_checkpoint(stem, model, model_meta(cfg))
    return model.eval(), meta


OUT_SCALE = (fx.POS_SCALE, 2.0)
"""The planner's output frame: per step (s / 20 m along the route from the ego's projection, lateral offset d
from the route centreline / 2 m (left +), heading offset from the route heading [rad])."""


def route_frame_target(obs: Observation, xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """World rear-axle poses [16] -> the output frame [16, 3] (scaled), the inverse of ``route_frame_trajectory``."""
    out = np.zeros((len(xy), 3), np.float32)
    for i, p in enumerate(np.asarray(xy, np.float64)):
        s, d, _ = project(obs.route_xy, obs.route_s, p)
        h_r = float(np.interp(s, obs.route_s, obs.route_heading))
        out[i] = (s / OUT_SCALE[0], d / OUT_SCALE[1], (heading[i] - h_r + np.pi) % (2 * np.pi) - np.pi)
    return out


def route_frame_trajectory(obs: Observation, pred: np.ndarray) -> Trajectory:
    """[16, 3] output-frame steps at 0.5 .. 8 s -> a world-frame 8 s Trajectory.

    Like GameFormer-Planner's refinement with the reference path, the decoding uses the route polyline (the
    observation's, 300 m): the network chooses progress and offset, the route supplies the geometry. Progress is
    made non-decreasing (the ego does not reverse)."""
    p = np.asarray(pred, np.float64)
    s = np.maximum.accumulate(np.maximum(p[:, 0] * OUT_SCALE[0], 0.0))
    d = p[:, 1] * OUT_SCALE[1]
    rs, rxy, rh = obs.route_s, obs.route_xy, obs.route_heading
    x = np.interp(s, rs, rxy[:, 0])
    y = np.interp(s, rs, rxy[:, 1])
    h = np.interp(s, rs, rh)
    over = s > rs[-1]
    if over.any():  # past the observed route: straight on
        x[over] = rxy[-1, 0] + np.cos(rh[-1]) * (s[over] - rs[-1])
        y[over] = rxy[-1, 1] + np.sin(rh[-1]) * (s[over] - rs[-1])
    xy = np.stack([x - d * np.sin(h), y + d * np.cos(h)], -1)
    heading = h + p[:, 2]
    times = np.arange(N_STEPS + 1) * STEP_S
    xy = np.concatenate([np.asarray(obs.ego.rear_xy, np.float64)[None], xy])
    heading = np.concatenate([[float(obs.ego.heading)], np.unwrap(heading, period=2 * np.pi)])
    heading[1:] = heading[0] + (heading[1:] - heading[0] + np.pi) % (2 * np.pi) - np.pi
    return Trajectory(times, xy, heading, obs.scene_id)


class FastSlowAdapter:
    """The AsyncDriver-style adapter (see the module docstring).

    Args:
        benchmark: the suite's benchmark (unused; the registry passes it).
        weights: checkpoint stem of the fast planner; ``None`` builds a randomly initialised planner
            (``seed``) -- for tests and for training.
        slow_budget: the slow planner's search budget (see ``DeliberativePlanner``); ``None``: the budget the
            weights were trained with (their ``train_config.slow_budget``; :data:`DEFAULT_SLOW_BUDGET` for weights
            that do not say, for ``model`` and for an untrained planner), so a planner meets the slow planner whose
            latents it learned from.
        slow: a ready slow planner (overrides ``slow_budget``), e.g. one with another perception noise, or a
            :class:`~asscg.adapters.nuplan_like.llm.planner.LanguageSlowPlanner` (anything whose ``plan(obs)``
            returns a ``SlowDecision``).
        slow_planner: the slow planner as a config mapping (``SlowPlannerSpec``: ``{kind: language, backend:
            {kind: openai, base_url: ..., model: ...}}`` or ``{kind: deliberative, budget: 4}``), for grid and
            eval runs (``benchmark.adapter_options.slow_planner``); ignored when ``slow`` is given. Needs the
            ``llm`` extra for kind "language".
        model: a ready ``FastPlanner`` (overrides ``weights``).
        reanchor: present a cached latent re-anchored to the current frame (the decision it encodes, read from
            the time elapsed since its query and from the ego's position now; see ``encode_decision``) instead of
            replaying the latent as it was answered. Fresh guidance is unchanged.
        guidance_horizon_s: a cached latent older than this [s] is presented as the null vector (the plan it
            encodes has run out); ``None``: never.
        cues: which of the signals ("difficulty", "uncertainty") also enter the gate's cue vector, in this order
            of the tuple; default none (the paper's gate).
        signals: the scalar signals offered to hand-designed rows (``difficulty``, ``uncertainty`` triggers);
            ``uncertainty`` costs one more decoder pass per frame (counted in the encode time), so it is computed
            only when listed here or in ``cues``.
        mode_selection: how the trajectory is picked among the decoder's modes (:mod:`.mode_selection`):
            ``"learned"`` (the most probable) or ``"safe"`` (the most probable that a kinematic forecast of the
            agents in the fast range finds clear, else braked variants); ``None``: what the weights were
            trained with (their ``mode_selection``, else ``train_config.mode_selection``; ``"learned"`` for weights
            that say neither).
        safety: the settings of ``"safe"`` (default ``SafetyCheck()``).
    """

    name = ADAPTER_NAME
    guidance_dim = GUIDANCE_DIM
    CUE_NAMES = ("difficulty", "uncertainty")

    def __init__(self, benchmark: Any = None, weights: str | Path | None = DEFAULT_WEIGHTS,
                 slow_budget: int | None = None, slow: Any = None,
                 model: FastPlanner | None = None, seed: int = 0, slow_planner: dict | None = None,
                 reanchor: bool = False, guidance_horizon_s: float | None = None, cues: tuple[str, ...] = (),
                 signals: tuple[str, ...] = ("difficulty",), mode_selection: str | None = None,
                 safety: SafetyCheck | dict | None = None):
        trained_budget, trained_selection = DEFAULT_SLOW_BUDGET, DEFAULT_MODE_SELECTION
        if model is None:
            if weights is None:
                torch.manual_seed(seed)
                model = FastPlanner(FastPlannerConfig()).eval()
            else:
                model, meta = load_fast_planner(weights)
                recipe = meta.get("train_config", {})
                trained_budget = int(recipe.get("slow_budget", DEFAULT_SLOW_BUDGET))
                # the checkpoint's own choice (``mode_selection``) before its recipe's: a planner trained with one
                # selection can be promoted to drive with another
                trained_selection = str(meta.get("mode_selection", recipe.get("mode_selection",
                                                                            DEFAULT_MODE_SELECTION)))
        slow_budget = trained_budget if slow_budget is None else slow_budget
        self.mode_selection = trained_selection if mode_selection is None else mode_selection
        if self.mode_selection not in SELECTIONS:
            raise ValueError(f"{self.name}: mode_selection must be one of {SELECTIONS}, got {self.mode_selection!r}")
        self.safety = SafetyCheck(**safety) if isinstance(safety, dict) else (safety or SafetyCheck())
        self.model = model.eval()
        self.features = model.cfg.features
        self.token_dim = model.cfg.d_model
        if slow is None and slow_planner is not None:
            from ..llm.planner import make_slow_planner  # the language planner's backends need the llm extra

            slow = make_slow_planner(slow_planner, slow_budget)
        self.slow = slow or DeliberativePlanner(budget=slow_budget)
        self._timer = SlowPlannerTimer(self.slow)
        unknown = [c for c in cues if c not in self.CUE_NAMES]
        if unknown or len(set(cues)) != len(cues):
            raise ValueError(f"{self.name}: cues must be distinct names from {self.CUE_NAMES}, got {tuple(cues)}")
        if any(c not in self.CUE_NAMES for c in signals):
            raise ValueError(f"{self.name}: signals must be names from {self.CUE_NAMES}, got {tuple(signals)}")
        self.cue_names = tuple(cues)
        self.signal_names = tuple(dict.fromkeys((*signals, *cues)))
        self.cue_dim = len(self.cue_names)
        self.reanchor = bool(reanchor)
        if guidance_horizon_s is not None and not guidance_horizon_s > 0:
            raise ValueError(f"{self.name}: guidance_horizon_s must be > 0 or None, got {guidance_horizon_s!r}")
        self.guidance_horizon_s = guidance_horizon_s

    # -- contract ------------------------------------------------------------------------------------------------
    def reset(self, scenario: Scenario) -> None:
        pass  # no per-episode state: the buffer hands back each guidance with its age and decision

    def fork(self) -> "FastSlowAdapter":
        """A copy for re-simulation; it shares the (read-only) networks and keeps no per-episode state."""
        return copy.copy(self)

    @torch.no_grad()
    def encode(self, observation: Observation) -> SceneTokens:
        feats = fx.featurize(observation, self.features)
        tokens, mask = self.model.encoder(batch_one(feats))
        # the features ride along: the difficulty signal reads them
        return SceneTokens(tokens[0].numpy(), mask[0].numpy(), source=self.name, payload=feats)

    def cues(self, observation: Observation, tokens: SceneTokens, guidance: BufferedGuidance | None) -> GateCues:
        signals = {"difficulty": _difficulty(tokens.payload)}
        if "uncertainty" in self.signal_names:  # one more decoder pass per frame: only when asked for
            _, probs = self.plan_modes(tokens, None)
            ent = -(probs * np.log(np.maximum(probs, 1e-9))).sum() / np.log(len(probs))
            signals["uncertainty"] = float(np.clip(ent, 0.0, 1.0))
        vec = np.array([signals[c] for c in self.cue_names], np.float32)
        return GateCues(vec, signals, source=self.name)

    def query_slow(self, observation: Observation, tokens: SceneTokens) -> Guidance:
        z, intent, compute_s, dec = self._timer(observation)
        return Guidance(z, intent, compute_s, source=self.name, payload=dec)

    def check_guidance(self, guidance: np.ndarray | None) -> np.ndarray | None:
        if guidance is None:
            return None
        g = np.asarray(guidance)
        if g.ndim != 1 or g.shape[0] != self.guidance_dim:
            raise ContractError(f"{self.name}: guidance latent must have shape [{self.guidance_dim}], got "
                                f"{tuple(g.shape)}")
        if not np.issubdtype(g.dtype, np.number) or not np.all(np.isfinite(g)):
            raise ContractError(f"{self.name}: guidance latent contains NaN or inf")
        return g.astype(np.float32)

    @torch.no_grad()
    def plan_modes(self, tokens: SceneTokens, guidance: np.ndarray | None, age: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
        """All modes: ([M, 16, 3] output-frame steps (see ``OUT_SCALE``), [M] probabilities); ``age`` [frames]
        of the guidance (read by planners trained with ``age_input``)."""
        g = self.check_guidance(guidance)
        tk = torch.as_tensor(tokens.tokens)[None]
        mk = torch.as_tensor(tokens.mask)[None]
        traj, logits = self.model.decode(tk, mk, None if g is None else torch.as_tensor(g)[None],
                                         torch.tensor([float(age)]))
        return traj[0].numpy(), torch.softmax(logits[0], -1).numpy()

    def plan_fast(self, observation: Observation, tokens: SceneTokens,
                  guidance: BufferedGuidance | None) -> Trajectory:
        """The best mode of the decoder given the buffered guidance (``None``: the null vector)."""
        latent, age = (None, 0) if guidance is None else (guidance.latent, int(guidance.age))
        if self.guidance_horizon_s is not None and age * FRAME_S > self.guidance_horizon_s:
            latent, age = None, 0
        elif self.reanchor and age > 0 and guidance.payload is not None:
            latent = encode_decision(guidance.payload, observation, elapsed_s=age * FRAME_S)
        traj, probs = self.plan_modes(tokens, latent, age if self.model.cfg.age_input else 0)
        if self.mode_selection == "learned":
            return route_frame_trajectory(observation, traj[int(np.argmax(probs))])
        modes = {m: route_frame_trajectory(observation, traj[m]) for m in candidate_modes(probs, self.safety)}
        return select_safe(observation, modes, probs, self.safety)[0]


def _difficulty(feats: dict) -> float:
    ag = feats["agents"][feats["agents_mask"]]
    near = 0
    if len(ag):
        last = ag[:, (fx.HISTORY_FRAMES - 1) * 5:(fx.HISTORY_FRAMES - 1) * 5 + 2] * fx.POS_SCALE
        near = int((np.linalg.norm(last, axis=1) < 20.0).sum())
    lights = feats["lights"][feats["lights_mask"]]
    stop = float(np.any(lights[:, 2] + lights[:, 3] > 0)) if len(lights) else 0.0
    return float(np.clip(near / 5.0 + 0.5 * stop, 0.0, 1.0))


def make_adapter(benchmark: Any = None, **options: Any) -> FastSlowAdapter:
    """Registry factory: ``FastSlowAdapter(benchmark, **options)``."""
    return FastSlowAdapter(benchmark, **options)


def make_untrained_adapter(benchmark: Any = None, **options: Any) -> FastSlowAdapter:
    """A randomly initialised fast planner with a budget-0 slow planner: for tests and smoke runs of the tooling
    (``benchmark.adapter=nuplan_like.untrained``); never for results."""
    return FastSlowAdapter(benchmark, weights=None, slow_budget=options.pop("slow_budget", 0), **options)
