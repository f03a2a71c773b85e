"""The binary gate (paper appendix, simplified ASSCG): no buffer, no dt; attention-pooled fast tokens + the fast
trajectory encoded by a learned 2-layer MLP to 256-d (``GateConfig.cue_mlp_dim`` = the 24 trajectory cue channels)
+ ego status, through the core ``GateNetwork`` with the ``mlp`` backbone.

Training data per scene of the gate split (navval; the branches never saw it): the fast branch's tokens and cues
and both branches' PDMS. Branches are deterministic, so a sampled action's reward is read from the two scores
instead of re-running them: reward = PDMS[action] / 100 - lambda_slow * 1[SLOW] (potentials 0, terminal = PDMS).

- SL (``gate_sl``): labels = the better branch per scene (FAST on ties), class-balanced CE (``train_sft``).
- RL (``gate_rl``): rounds of G behaviour samples per scene from the current gate (entropy-shaped sampling),
  then the core's offline GRPO (group = the G samples of a scene, outcome advantages), KL to the SL gate.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from asscg.core.actions import Binary
from asscg.core.gate import GateConfig, GateNetwork
from asscg.core.policies import LearnedGate
from asscg.core.protocols import EpisodeContext, GateInput, Scenario, SceneTokens, GateCues
from asscg.core.records import EpisodeArrays
from asscg.core.sampling import BehaviourConfig
from asscg.core.tasks import load_gate, save_gate
from asscg.core.train.rl import RLConfig, train_rl
from asscg.core.train.sft import SFTConfig, train_sft

from .adapter import TRAJ_DIM

GATE_CONFIG = GateConfig(backbone="mlp", d_model=64, n_layers=2, head_size=16, use_buffer=False, use_dt=False,
                         cue_mlp_dim=TRAJ_DIM, cue_mlp_width=256)


@dataclass
class SceneSample:
    """One gate-split scene: fast tokens [N, D], cues [C], PDMS of fast and slow."""

    scene_id: str
    tokens: np.ndarray
    cues: np.ndarray
    fast: float
    slow: float


def _arrays(s: SceneSample, action: int, log_prob: float = 0.0, rollout: int = 0, policy: str = "label") -> EpisodeArrays:
    score = s.slow if action == Binary.SLOW else s.fast
    one = lambda v, dt=np.float32: np.array([v], dt)  # noqa: E731
    return EpisodeArrays(
        episode_id=f"{s.scene_id}/{policy}/{rollout}", scene_id=s.scene_id, scenario_type="", split="navval",
        policy=policy, rollout=rollout, seed=rollout, score=score, failed=False, tokens=s.tokens[None],
        mask=np.ones((1, len(s.tokens)), bool), buffer=np.zeros((1, 1), np.float32), dt=np.zeros(1, np.int32),
        cues=s.cues[None], action=one(action, np.int64), proposed=one(action, np.int64), forced=np.zeros(1, bool),
        log_prob=one(log_prob), h_norm=one(0.0), temperature=one(1.0), epsilon=one(0.0),
        potentials=np.zeros(2, np.float32), terminal=score / 100.0)


def new_gate(token_dim: int, cue_dim: int, seed: int = 0) -> GateNetwork:
    import torch

    torch.manual_seed(seed)
    return GateNetwork(GATE_CONFIG, token_dim, 1, cue_dim, len(Binary))


def fit_gate_sl(samples: list[SceneSample], epochs: int = 60, seed: int = 0, progress: bool = False):
    """The SL gate: class-balanced CE on the better branch per scene (FAST on ties). -> (model, SFT stats)."""
    model = new_gate(samples[0].tokens.shape[1], samples[0].cues.shape[0], seed)
    labels = [_arrays(s, int(s.slow > s.fast)) for s in samples]
    stats = train_sft(model, labels, SFTConfig(epochs=epochs, batch_size=32, lr=1e-3, seed=seed), progress=progress)
    return model.eval(), stats


def train_gate_sl(samples: list[SceneSample], out: Path, epochs: int = 60, seed: int = 0) -> Path:
    stem = out / "gate_sl"
    if stem.with_suffix(".json").exists():
        return stem
    model, stats = fit_gate_sl(samples, epochs, seed, progress=True)
    save_gate(stem, model, "binary", {"row": "gate_sl", "train_stats": {"loss": stats.loss[-1],
                                                                       "accuracy": stats.accuracy[-1]}})
    return stem


def _behaviour(model: GateNetwork, samples: list[SceneSample], group: int, seed: int) -> list[EpisodeArrays]:
    gate = LearnedGate(model, "gate_rl", sample=True, behaviour=BehaviourConfig(), salt=seed,
                       force_query_on_empty=False)
    out = []
    for s in samples:
        for g in range(group):
            gate.reset(EpisodeContext(Scenario(s.scene_id, "", 0), seed * 1000 + g, 1))
            inp = GateInput(0, SceneTokens(s.tokens, np.ones(len(s.tokens), bool)), np.zeros(1, np.float32), True, 0,
                            GateCues(s.cues))
            d = gate.act(inp)
            out.append(_arrays(s, d.action, d.log_prob, g, "gate_rl"))
    return out


def rl_config(lambda_slow: float, group_scale: str = "global", epochs: int = 8) -> RLConfig:
    """The gate's GRPO settings (outcome advantages over the G samples of a scene, KL to the SL gate)."""
    return RLConfig(algo="grpo", gamma=1.0, lambda_call=lambda_slow, advantage="outcome", epochs=epochs,
                    batch_episodes=64, lr=3e-4, beta=0.02, group_scale=group_scale)


def fit_gate_rl(samples: list[SceneSample], reference: GateNetwork, *, lambda_slow: float, rounds: int = 1,
                group: int = 8, epochs: int = 8, seed: int = 0, group_scale: str = "global",
                progress: bool = False) -> tuple[GateNetwork, dict]:
    """GRPO on the binary action from ``reference`` (the SL gate, also the KL anchor). -> (model, last stats).

    ``lambda_slow`` is the cost of one slow call in PDMS/100 units (0.003 = 0.3 PDMS points). ``group_scale``
    "global" divides the centred rewards by one pooled RMS: with per-scene std, a scene whose two branches
    differ by 0.1 PDMS weighs as much as a rescue worth 90.
    """
    model = copy.deepcopy(reference)
    cfg = rl_config(lambda_slow, group_scale, epochs)
    last = {}
    for r in range(rounds):
        episodes = _behaviour(model, samples, group, seed * 100 + r)
        model.train()
        stats = train_rl(model, reference, episodes, dataclasses.replace(cfg, seed=seed * 100 + r),
                         cost_action=int(Binary.SLOW), progress=progress)
        model.eval()
        last = stats.last
    return model, last


def train_gate_rl(samples: list[SceneSample], out: Path, sl_stem: Path, *, lambda_slow: float, rounds: int = 1,
                  group: int = 8, epochs: int = 8, seed: int = 0, group_scale: str = "global") -> Path:
    """``fit_gate_rl`` from the SL gate saved at ``sl_stem``; saved as ``out/gate_rl`` (skipped if present)."""
    stem = out / "gate_rl"
    if stem.with_suffix(".json").exists():
        return stem
    reference, _ = load_gate(sl_stem)
    model, last = fit_gate_rl(samples, reference, lambda_slow=lambda_slow, rounds=rounds, group=group,
                              epochs=epochs, seed=seed, group_scale=group_scale, progress=True)
    save_gate(stem, model, "binary", {"row": "gate_rl", "lambda_slow": lambda_slow, "rounds": rounds,
                                      "group_scale": group_scale, "train_stats": last})
    return stem
