"""Stage II: compute-aware offline RL of the gate from logged behaviour rollouts (paper section 5 + supplementary).

The logs come from the frozen SFT gate sampled with the entropy-shaped behaviour policy
(``asscg.core.sampling``); every step carries the behaviour log-probability ``log b`` of its proposed action.
Rewards are potential-shaped with a per-call cost (``asscg.core.rewards``). Two advantage estimators share one
loss:

- GRPO: the group is the R rollouts of one scene; the advantage is the group-normalised discounted
  return-to-go per step (or the group-normalised episode return broadcast to all steps). No critic.
- PPO: GAE(gamma, lambda) on the gate's value head, lambda-return targets for the value loss.

Loss (minimised), averaged over the valid, non-forced steps of a mini-batch:

    -min(rho~ A, clip(rho~, 1 - eps, 1 + eps) A) + beta * k3(pi_theta, pi_ref) - eta * H(pi_theta)
    [+ value_coef * (V - R_hat)^2 for PPO]

with rho~ = min(pi_theta(a) / b(a), rho_max). The pure functions below are the algorithm; ``train_rl`` is the
loop that feeds them.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..gate_io import GateBatch
from ..records import EpisodeArrays
from ..rewards import discounted_returns, shaped_rewards

# A step whose behaviour probability is 1 (log b = 0) had a single allowed action -- or came from a fixed,
# non-sampling policy -- so it carries no decision to learn from and is excluded like a forced step.
_DETERMINISTIC_LOGP = -1e-6


# ---------------------------------------------------------------------------------------------------------------
# Pure RL math
# ---------------------------------------------------------------------------------------------------------------


def compute_gae(rewards, values, *, gamma: float, lam: float, last_value: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation for one episode.

    ``delta_t = r_t + gamma V_{t+1} - V_t`` (``V_T = last_value``, 0 for a terminal end),
    ``A_t = sum_k (gamma lam)^k delta_{t+k}``, and the lambda-return ``R_t = A_t + V_t``.

    Args:
        rewards, values: [T].

    Returns:
        (advantages [T], returns [T]) float64.
    """
    r = np.asarray(rewards, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if r.ndim != 1 or r.shape != v.shape:
        raise ValueError(f"rewards and values must both be [T], got {r.shape} and {v.shape}")
    adv = np.empty_like(r)
    acc, next_v = 0.0, float(last_value)
    for t in range(r.shape[0] - 1, -1, -1):
        delta = r[t] + gamma * next_v - v[t]
        acc = delta + gamma * lam * acc
        adv[t] = acc
        next_v = v[t]
    return adv, adv + v


def group_advantages(returns, valid=None, eps: float = 1e-8, *, scale: bool = True) -> np.ndarray:
    """Per-step group normalisation across the G rollouts of one scene.

    ``A[g, t] = (R[g, t] - mean_g R[:, t]) / (std_g R[:, t] + eps)`` over the rollouts valid at step t, with the
    **population** standard deviation (ddof = 0), so a normalised column has unit RMS whatever G is. A column
    with fewer than two valid rollouts, and every invalid entry, gets 0.

    Args:
        returns: [G, T] returns (e.g. return-to-go per step, or [G, 1] episode returns).
        valid: [G, T] bool, default all valid.
        eps: added to the std (a group with identical returns gets advantage 0).
        scale: divide by the group std (GRPO); False only centres (``R - mean``), for a caller that scales
            all groups by one pooled constant instead (``RLConfig.group_scale = "global"``).

    Returns:
        [G, T] float64 advantages.
    """
    r = np.asarray(returns, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"returns must be [G, T], got shape {r.shape}")
    m = np.ones(r.shape, bool) if valid is None else np.asarray(valid, dtype=bool)
    if m.shape != r.shape:
        raise ValueError(f"valid must have the shape of returns {r.shape}, got {m.shape}")
    n = m.sum(0)
    safe_n = np.maximum(n, 1)
    mean = np.where(m, r, 0.0).sum(0) / safe_n
    var = np.where(m, (r - mean) ** 2, 0.0).sum(0) / safe_n
    adv = (r - mean) / (np.sqrt(var) + eps) if scale else r - mean
    return np.where(m & (n >= 2), adv, 0.0)


def global_scale(centred: Sequence[np.ndarray], eps: float = 1e-8) -> list[np.ndarray]:
    """Divide group-centred advantages by their pooled RMS over all groups and steps (one constant).

    Unlike the per-group std, this keeps how much a scene's rollouts differ: a group whose returns differ by
    0.1 points no longer gets the same weight as one whose returns differ by 50 (REINFORCE++'s global
    normalisation; Dr. GRPO drops the per-group std for the same reason). All-zero input stays zero.
    """
    pool = np.concatenate([np.ravel(a) for a in centred]) if centred else np.zeros(0)
    nz = pool[pool != 0.0]
    rms = float(np.sqrt(np.mean(nz ** 2))) if nz.size else 1.0
    return [np.asarray(a, np.float64) / (rms + eps) for a in centred]


def clipped_policy_objective(logp_new: torch.Tensor, logp_behaviour: torch.Tensor, advantages: torch.Tensor, *,
                             clip: float, rho_max: float) -> torch.Tensor:
    """Per-step clipped, truncated importance-weighted objective (to be maximised), as in the paper.

    ``rho = exp(logp_new - logp_behaviour)``, ``rho~ = min(rho, rho_max)``,
    ``objective = min(rho~ A, clip(rho~, 1 - clip, 1 + clip) A)``. All tensors share one shape.
    """
    rho = torch.exp(logp_new - logp_behaviour).clamp(max=rho_max)
    return torch.minimum(rho * advantages, rho.clamp(1.0 - clip, 1.0 + clip) * advantages)


def kl_k3(logp_new_at_a: torch.Tensor, logp_ref_at_a: torch.Tensor) -> torch.Tensor:
    """Schulman's k3 KL estimator at the taken action: ``pi_ref/pi - log(pi_ref/pi) - 1`` (>= 0, 0 iff equal)."""
    d = logp_ref_at_a - logp_new_at_a
    return torch.exp(d) - d - 1.0


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """Entropy [nats] of ``softmax(logits)`` over the last axis ([..., A] -> [...])."""
    logp = F.log_softmax(logits, dim=-1)
    return -(logp.exp() * logp).sum(-1)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over ``mask``; 0 (keeping the graph) when the mask is empty."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    """``1 - Var(target - pred) / Var(target)`` (nan when the target has no variance), as in cleanrl."""
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var


# ---------------------------------------------------------------------------------------------------------------
# Config, stats, loop
# ---------------------------------------------------------------------------------------------------------------


RL_ALGOS = ("grpo", "ppo")
"""The offline RL algorithms (``RLConfig.algo``)."""


@dataclass(frozen=True)
class RLConfig:
    """Offline-RL hyper-parameters (paper defaults).

    Attributes:
        algo: "grpo" (group-normalised returns, no critic) or "ppo" (GAE on the value head).
        gamma: discount of returns and of the potential shaping.
        gae_lambda: GAE lambda (PPO).
        lambda_call: reward cost per slow call [score / 100], >= 0.
        clip: PPO clip range epsilon on the truncated importance ratio.
        rho_max: truncation of the importance ratio pi_theta / b.
        beta: weight of the k3 KL to the frozen reference (SFT) policy.
        eta: entropy-bonus weight.
        value_coef: value-loss weight lambda_V (PPO).
        lr, weight_decay, grad_clip: AdamW and gradient-norm clipping.
        epochs: passes over the logged episodes per ``train_rl`` call.
        batch_episodes: whole episodes per mini-batch.
        advantage: GRPO advantage, "return_to_go" (per step) or "outcome" (episode return on every step).
        group_scale: GRPO advantage scale: "group" (divide by each group's std, the paper's GRPO) or "global"
            (centre per group, divide by one pooled RMS: a scene's weight follows how much its rollouts differ).
        norm_adv: PPO only: normalise the GAE advantages over all training steps of the call (cleanrl's
            ``norm_adv``; GRPO advantages are group-normalised already).
        recompute_advantages: PPO only: recompute GAE and the lambda-return targets from the current value head
            at the start of every epoch after the first (the value head is untrained at the first offline round,
            so advantages from it alone would be noise).
        seed: seeds torch (inside a forked RNG) and the mini-batch shuffling.
    """

    algo: str = "grpo"
    gamma: float = 0.99
    gae_lambda: float = 0.95
    lambda_call: float = 0.001
    clip: float = 0.2
    rho_max: float = 10.0
    beta: float = 0.01
    eta: float = 0.01
    value_coef: float = 0.5
    lr: float = 1e-4
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    epochs: int = 4
    batch_episodes: int = 16
    advantage: str = "return_to_go"
    group_scale: str = "group"
    norm_adv: bool = True
    recompute_advantages: bool = True
    seed: int = 0

    def __post_init__(self):
        if self.algo not in RL_ALGOS:
            raise ValueError(f"RLConfig.algo must be 'grpo' or 'ppo', got {self.algo!r}")
        if self.advantage not in ("return_to_go", "outcome"):
            raise ValueError(f"RLConfig.advantage must be 'return_to_go' or 'outcome', got {self.advantage!r}")
        if self.group_scale not in ("group", "global"):
            raise ValueError(f"RLConfig.group_scale must be 'group' or 'global', got {self.group_scale!r}")
        checks = {
            "gamma": 0 <= self.gamma <= 1,
            "gae_lambda": 0 <= self.gae_lambda <= 1,
            "lambda_call": self.lambda_call >= 0 and math.isfinite(self.lambda_call),
            "clip": 0 < self.clip < 1,
            "rho_max": self.rho_max >= 1 + self.clip,
            "beta": self.beta >= 0,
            "eta": self.eta >= 0,
            "value_coef": self.value_coef >= 0,
            "lr": self.lr > 0,
            "weight_decay": self.weight_decay >= 0,
            "grad_clip": self.grad_clip > 0,
            "epochs": isinstance(self.epochs, int) and self.epochs >= 1,
            "batch_episodes": isinstance(self.batch_episodes, int) and self.batch_episodes >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"RLConfig.{name} is out of range: {getattr(self, name)!r}")


@dataclass
class RLStats:
    """Per-epoch diagnostics under cleanrl's names.

    ``history[e]`` holds, for epoch e (step-weighted means over the epoch's mini-batches):
    ``losses/policy_loss``, ``losses/value_loss`` (0 for GRPO), ``losses/entropy``, ``losses/approx_kl`` (k3 from
    the policy at the start of the call to the current one), ``losses/clipfrac`` (share of steps with
    |rho~ - 1| > clip), ``losses/kl_ref`` (k3 to the reference), ``losses/explained_variance`` (PPO) and
    ``charts/mean_return`` (mean discounted episode return of the logs, score / 100).

    Attributes:
        history: one dict per epoch.
        n_episodes, n_groups: logged episodes and scenes.
        n_train_steps: steps that enter the loss (valid, not forced, behaviour not deterministic).
    """

    history: list[dict[str, float]] = field(default_factory=list)
    n_episodes: int = 0
    n_groups: int = 0
    n_train_steps: int = 0

    @property
    def last(self) -> dict[str, float]:
        return self.history[-1] if self.history else {}


@contextmanager
def _seeded(seed: int, device: torch.device):
    # Seed torch (dropout etc.) without clobbering the caller's global RNG state.
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        yield


def _pad(arrays: Sequence[np.ndarray], length: int, dtype, device) -> torch.Tensor:
    out = np.zeros((len(arrays), length), dtype=dtype)
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a
    return torch.from_numpy(out).to(device)


@torch.no_grad()
def _policy_pass(model: nn.Module, episodes: Sequence[EpisodeArrays], actions: Sequence[np.ndarray],
                 batch_episodes: int, device) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Log-probabilities of ``actions`` and values of one frozen pass (eval mode), per episode."""
    was_training = model.training
    model.eval()
    logps, values = [], []
    for s in range(0, len(episodes), batch_episodes):
        chunk = episodes[s : s + batch_episodes]
        logits, v = model(GateBatch.from_episodes(chunk).to(device))
        t = logits.shape[1]
        a = _pad(actions[s : s + batch_episodes], t, np.int64, device)
        lp = F.log_softmax(logits.float(), -1).gather(-1, a.unsqueeze(-1)).squeeze(-1).cpu().numpy()
        vv = v.float().cpu().numpy() if v is not None else np.zeros_like(lp)
        for i, e in enumerate(chunk):
            logps.append(lp[i, : e.n_frames].astype(np.float64))
            values.append(vv[i, : e.n_frames].astype(np.float64))
    model.train(was_training)
    return logps, values


def _grpo_advantages(returns: list[np.ndarray], episodes: Sequence[EpisodeArrays], outcome: bool,
                     group_scale: str = "group") -> list[np.ndarray]:
    groups: dict[str, list[int]] = {}
    for i, e in enumerate(episodes):
        groups.setdefault(e.scene_id, []).append(i)
    per_group = group_scale == "group"
    adv: list[np.ndarray] = [np.zeros(0)] * len(episodes)
    for members in groups.values():
        if outcome:
            a = group_advantages(np.array([[returns[i][0]] for i in members]), scale=per_group)[:, 0]
            for i, ai in zip(members, a):
                adv[i] = np.full(episodes[i].n_frames, ai)
            continue
        t = max(episodes[i].n_frames for i in members)
        r = np.zeros((len(members), t))
        valid = np.zeros((len(members), t), bool)
        for j, i in enumerate(members):
            r[j, : returns[i].shape[0]] = returns[i]
            valid[j, : returns[i].shape[0]] = True
        a = group_advantages(r, valid, scale=per_group)
        for j, i in enumerate(members):
            adv[i] = a[j, : episodes[i].n_frames]
    return adv if per_group else global_scale(adv)


def _ppo_advantages(rewards, values, train_mask, cfg: "RLConfig") -> tuple[list[np.ndarray], list[np.ndarray]]:
    """GAE advantages (optionally normalised over the training steps) and lambda-return targets per episode."""
    gae = [compute_gae(r, v, gamma=cfg.gamma, lam=cfg.gae_lambda) for r, v in zip(rewards, values)]
    advantages, targets = [a for a, _ in gae], [r for _, r in gae]
    n = int(sum(m.sum() for m in train_mask))
    if cfg.norm_adv and n > 1:
        pool = np.concatenate([a[m] for a, m in zip(advantages, train_mask)])
        advantages = [(a - pool.mean()) / (pool.std() + 1e-8) for a in advantages]
    return advantages, targets


def train_rl(model: nn.Module, reference_model: nn.Module, episodes: Sequence[EpisodeArrays], cfg: RLConfig, *,
             cost_action: int = 0, progress: bool = False) -> RLStats:
    """One round of offline RL on logged behaviour episodes; updates ``model`` in place.

    Rounds of collect -> train are done by calling this again on fresh logs; nothing but the model carries
    over (a new optimiser per call).

    The policy action of a step is the logged ``proposed`` (what ``log_prob`` belongs to); the call cost is paid
    by the applied ``action``. Steps enter the losses only when valid, not ``forced`` and drawn from a real
    choice (``log_prob < 0``: a step with a single allowed action, such as frame 0, has log b = 0). Reference
    log-probs, the start policy (for ``approx_kl``) and the advantages are computed once per call; PPO refreshes
    GAE from its value head each epoch (``recompute_advantages``).

    Args:
        model: the gate being trained, ``forward(GateBatch) -> (logits [B, T, A], values [B, T])``.
        reference_model: the frozen SFT gate for the KL term (put in eval mode, run without gradients).
        episodes: logged episodes with ``proposed``, ``log_prob`` (behaviour), ``action``, ``forced``,
            ``potentials`` [T+1] and ``terminal`` (score / 100). GRPO groups them by ``scene_id``.
        cfg: hyper-parameters.
        cost_action: the applied action that pays ``lambda_call`` (QCD.QUERY = 0; Binary.SLOW = 1 one-shot).
        progress: show a tqdm bar over epochs.

    Returns:
        Per-epoch diagnostics.
    """
    if not episodes:
        raise ValueError("train_rl needs at least one logged episode")
    if reference_model is model:
        raise ValueError("reference_model must be a separate (frozen) copy of the policy, not the model itself")
    episodes = list(episodes)
    device = next(model.parameters()).device
    reference_model.eval()

    # ALGO LOGIC: rewards, returns and the steps that enter the loss.
    rewards = [shaped_rewards(e.potentials, e.action == cost_action, gamma=cfg.gamma, lambda_call=cfg.lambda_call,
                              terminal=e.terminal) for e in episodes]
    returns = [discounted_returns(r, cfg.gamma) for r in rewards]
    actions = [np.asarray(e.proposed, dtype=np.int64) for e in episodes]
    logp_b = [np.asarray(e.log_prob, dtype=np.float64) for e in episodes]
    train_mask = [~np.asarray(e.forced, bool) & (lb < _DETERMINISTIC_LOGP) for e, lb in zip(episodes, logp_b)]
    n_train = int(sum(m.sum() for m in train_mask))

    stats = RLStats(n_episodes=len(episodes), n_groups=len({e.scene_id for e in episodes}), n_train_steps=n_train)
    mean_return = float(np.mean([g[0] for g in returns]))
    rng = np.random.default_rng(cfg.seed)
    with _seeded(cfg.seed, device):
        # ALGO LOGIC: frozen quantities of this round -- reference log-probs, start policy, advantages.
        logp_ref, _ = _policy_pass(reference_model, episodes, actions, cfg.batch_episodes, device)
        logp_old, values_old = _policy_pass(model, episodes, actions, cfg.batch_episodes, device)
        if cfg.algo == "grpo":
            advantages = _grpo_advantages(returns, episodes, outcome=cfg.advantage == "outcome",
                                          group_scale=cfg.group_scale)
            targets = None
        else:
            advantages, targets = _ppo_advantages(rewards, values_old, train_mask, cfg)

        # BOILERPLATE: optimiser and epoch loop over shuffled mini-batches of whole episodes.
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        epochs = range(cfg.epochs)
        if progress:
            from tqdm.auto import tqdm

            epochs = tqdm(epochs, desc=f"rl/{cfg.algo}", unit="epoch")
        model.train()
        for epoch in epochs:
            if cfg.algo == "ppo" and cfg.recompute_advantages and epoch > 0:
                # The critic starts untrained in an offline round; refresh GAE with the value head fitted so far.
                _, values_now = _policy_pass(model, episodes, actions, cfg.batch_episodes, device)
                advantages, targets = _ppo_advantages(rewards, values_now, train_mask, cfg)
            order = rng.permutation(len(episodes))
            sums: dict[str, float] = {}
            n_seen = 0
            v_pred, v_target = [], []
            for s in range(0, len(order), cfg.batch_episodes):
                idx = order[s : s + cfg.batch_episodes]
                chunk = [episodes[i] for i in idx]
                batch = GateBatch.from_episodes(chunk).to(device)
                t = batch.valid.shape[1]

                def col(xs, dtype=np.float32):
                    return _pad([xs[i] for i in idx], t, dtype, device)

                mask = col(train_mask, bool) & batch.valid
                n_mb = int(mask.sum())
                if n_mb == 0:
                    continue
                a, adv = col(actions, np.int64), col(advantages)

                logits, values = model(batch)
                logp_all = F.log_softmax(logits.float(), -1)
                logp = logp_all.gather(-1, a.unsqueeze(-1)).squeeze(-1)

                # ALGO LOGIC: clipped truncated-IS objective, KL to the reference, entropy bonus, value loss.
                objective = clipped_policy_objective(logp, col(logp_b), adv, clip=cfg.clip, rho_max=cfg.rho_max)
                policy_loss = -masked_mean(objective, mask)
                kl_ref = masked_mean(kl_k3(logp, col(logp_ref)), mask)
                ent = masked_mean(entropy(logits.float()), mask)
                loss = policy_loss + cfg.beta * kl_ref - cfg.eta * ent
                value_loss = torch.zeros((), device=device)
                if cfg.algo == "ppo":
                    ret = col(targets)
                    value_loss = masked_mean((values.float() - ret) ** 2, mask)
                    loss = loss + cfg.value_coef * value_loss
                    v_pred.append(values.detach().float()[mask].cpu().numpy())
                    v_target.append(ret[mask].cpu().numpy())

                opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                opt.step()

                # BOILERPLATE: diagnostics, step-weighted over the epoch.
                with torch.no_grad():
                    rho = torch.exp(logp - col(logp_b)).clamp(max=cfg.rho_max)
                    diag = {
                        "losses/policy_loss": float(policy_loss),
                        "losses/value_loss": float(value_loss),
                        "losses/entropy": float(ent),
                        # http://joschu.net/blog/kl-approx.html -- drift from the round's starting policy.
                        "losses/approx_kl": float(masked_mean(kl_k3(col(logp_old), logp), mask)),
                        "losses/clipfrac": float(masked_mean(((rho - 1.0).abs() > cfg.clip).float(), mask)),
                        "losses/kl_ref": float(kl_ref),
                    }
                for k, v in diag.items():
                    sums[k] = sums.get(k, 0.0) + v * n_mb
                n_seen += n_mb

            row = {k: v / n_seen for k, v in sums.items()} if n_seen else {
                k: 0.0 for k in ("losses/policy_loss", "losses/value_loss", "losses/entropy", "losses/approx_kl",
                                 "losses/clipfrac", "losses/kl_ref")}
            if cfg.algo == "ppo":
                row["losses/explained_variance"] = (
                    explained_variance(np.concatenate(v_pred), np.concatenate(v_target)) if v_pred else float("nan"))
            row["charts/mean_return"] = mean_return
            stats.history.append(row)
            if progress:
                epochs.set_postfix(pl=f"{row['losses/policy_loss']:.4f}", kl=f"{row['losses/kl_ref']:.4f}")
    return stats
