"""Stage I: supervised fine-tuning of the gate on the best fixed query schedule of each scene (paper section 5).

For every training scene the fixed schedules (stride K in {1, 3, 5, 10, 20, 50, 100} and Never) are rolled
out; the highest-scoring rollout's per-frame applied actions are the pseudo labels. The gate is trained as a
per-frame classifier with class-balanced, label-smoothed cross-entropy. Frame 0 (always forced to QUERY) and
frames the buffer's rules overrode carry no decision and are masked from the loss.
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


@dataclass(frozen=True)
class SFTConfig:
    """SFT hyper-parameters (paper defaults for the optimiser and loss).

    Attributes:
        lr: AdamW peak learning rate.
        weight_decay: AdamW weight decay.
        warmup_frac: fraction of optimiser steps with linear warm-up before the cosine decay to 0.
        label_smoothing: uniform label smoothing in [0, 1).
        grad_clip: gradient-norm clip (> 0).
        epochs: passes over the labelled episodes.
        batch_size: episodes per optimiser step.
        class_balance: weight each class by its inverse label frequency (avoids a CACHE-only gate).
        class_balance_power: p in [0, 1] of the weights ``n_c^-p`` (1: inverse frequency; 0.5: inverse square
            root, which keeps a class that only a few scenes label -- e.g. DROP from two Never-best scenes of 48 --
            from outweighing the frequent ones tenfold; 0: unweighted).
        seed: seeds torch (inside a forked RNG) and the shuffling.
        null_last_on_tie: among a scene's equally scored schedules, prefer those that never show the fast planner
            the null vector (the action space's ``null``, e.g. DROP) before counting costly actions. In a
            deterministic closed-loop world many scenes score the same under Never as under sparse querying;
            with the plain tie-break (fewer costly actions first) each such tie labels every frame DROP, although
            it shows only that the guidance did not matter there, not that it harmed. False: the plain tie-break.
        skip_uninformative: leave out of the labels the scenes on which every schedule scores the same: their
            label would be the tie-break alone.
        tie_break: among equally scored schedules (after ``null_last_on_tie``), "fewer_calls" takes the one with
            the fewest costly actions (compute-aware; the default), "more_calls" the one with the most. A tie on
            an easy training scene says the guidance did not matter there; "more_calls" keeps it where the
            evidence is absent and leaves the saving to RL's call penalty.
    """

    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup_frac: float = 0.1
    label_smoothing: float = 0.05
    grad_clip: float = 1.0
    epochs: int = 20
    batch_size: int = 16
    class_balance: bool = True
    class_balance_power: float = 1.0
    seed: int = 0
    null_last_on_tie: bool = False
    skip_uninformative: bool = False
    tie_break: str = "fewer_calls"

    def __post_init__(self):
        checks = {
            "lr": self.lr > 0,
            "weight_decay": self.weight_decay >= 0,
            "warmup_frac": 0 <= self.warmup_frac < 1,
            "label_smoothing": 0 <= self.label_smoothing < 1,
            "grad_clip": self.grad_clip > 0,
            "epochs": isinstance(self.epochs, int) and self.epochs >= 1,
            "batch_size": isinstance(self.batch_size, int) and self.batch_size >= 1,
            "class_balance_power": isinstance(self.class_balance_power, (int, float))
            and 0 <= self.class_balance_power <= 1,
            "tie_break": self.tie_break in TIE_BREAKS,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"SFTConfig.{name} is out of range: {getattr(self, name)!r}")


TIE_BREAKS = ("fewer_calls", "more_calls")


@dataclass
class SFTStats:
    """Per-epoch training curves (training-set figures, accumulated over each epoch's mini-batches).

    Attributes:
        loss: [epochs] weighted mean loss.
        accuracy: [epochs] accuracy over labelled steps.
        class_accuracy: [epochs][A] per-class accuracy (nan for a class without labels).
        lr: [epochs] learning rate at the end of each epoch.
        class_counts: [A] labelled steps per class.
        class_weights: [A] loss weight per class (label-frequency weighted mean 1; 0 for absent classes).
        n_steps: labelled (unmasked) steps.
    """

    loss: list[float] = field(default_factory=list)
    accuracy: list[float] = field(default_factory=list)
    class_accuracy: list[list[float]] = field(default_factory=list)
    lr: list[float] = field(default_factory=list)
    class_counts: list[int] = field(default_factory=list)
    class_weights: list[float] = field(default_factory=list)
    n_steps: int = 0


def best_schedule_labels(episodes: Sequence[EpisodeArrays], cost_action: int = 0, *, null_action: int | None = None,
                         skip_uninformative: bool = False, tie_break: str = "fewer_calls") -> list[EpisodeArrays]:
    """The label episode of each scene: the highest score, then (with ``null_action``) fewer frames of the null
    action, then fewer costly actions (``cost_action``: the action space's ``costly``, QUERY or SLOW), then the
    policy name.

    Args:
        null_action: the action space's ``null`` (e.g. DROP) to rank last among equal scores
            (``SFTConfig.null_last_on_tie``); None ranks by costly actions alone.
        skip_uninformative: leave out scenes whose episodes all have the same score (nothing to learn from the
            choice between them).
        tie_break: "fewer_calls" (fewer costly actions first) or "more_calls" (more first).

    Returns one episode per kept ``scene_id``, sorted by scene id.
    """
    best: dict[str, EpisodeArrays] = {}
    scores: dict[str, set[float]] = {}

    def key(e: EpisodeArrays):
        n_null = 0 if null_action is None else int(np.sum(e.action == null_action))
        n_calls = int(np.sum(e.action == cost_action))
        return (-e.score, n_null, n_calls if tie_break == "fewer_calls" else -n_calls, e.policy, e.episode_id)

    if tie_break not in TIE_BREAKS:
        raise ValueError(f"tie_break must be one of {TIE_BREAKS}, got {tie_break!r}")

    for e in episodes:
        scores.setdefault(e.scene_id, set()).add(float(e.score))
        if e.scene_id not in best or key(e) < key(best[e.scene_id]):
            best[e.scene_id] = e
    keep = [s for s in sorted(best) if not (skip_uninformative and len(scores[s]) == 1)]
    return [best[s] for s in keep]


def label_mask(ep: EpisodeArrays) -> np.ndarray:
    """[T] bool: the frames that carry a label (not forced; not frame 0 of a closed-loop episode)."""
    m = ~np.asarray(ep.forced, dtype=bool)
    if m.shape[0] > 1:  # a one-shot (single-frame) episode has no forced frame 0: its only frame is the label
        m[0] = False
    return m


def class_weights(counts: np.ndarray, balance: bool = True, power: float = 1.0) -> np.ndarray:
    """Inverse-frequency weights ``n_c^-power`` over the present classes (0 for absent ones); ``power=1`` gives
    ``N / (K n_c)`` for K present classes.

    Normalised so that the label-frequency weighted mean is 1; with ``balance=False`` all ones.
    """
    counts = np.asarray(counts, dtype=np.float64)
    if not balance:
        return np.ones_like(counts)
    present = counts > 0
    w = np.zeros_like(counts)
    w[present] = counts[present] ** -float(power)
    return w * counts.sum() / (counts * w).sum()


def smoothed_cross_entropy(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor, mask: torch.Tensor,
                           smoothing: float) -> torch.Tensor:
    """Class-weighted, label-smoothed cross-entropy over the masked steps.

    ``sum_i w_{y_i} CE(q_i, p_i) / sum_i w_{y_i}`` with ``q_i = (1 - s) onehot(y_i) + s / A``.
    Shapes: logits [..., A], labels/mask [...]; weights [A]. Returns 0 when nothing is masked in.
    """
    logp = F.log_softmax(logits.float(), dim=-1)
    nll = -logp.gather(-1, labels.clamp_min(0).unsqueeze(-1)).squeeze(-1)
    per_step = (1.0 - smoothing) * nll - smoothing * logp.mean(-1)
    w = weights[labels.clamp_min(0)] * mask.float()
    return (per_step * w).sum() / w.sum().clamp_min(1e-12)


def cosine_warmup(total_steps: int, warmup_frac: float):
    """LR multiplier per optimiser step: linear warm-up to 1 over ``warmup_frac`` of the steps, then cosine to 0."""
    warm = max(1, int(round(warmup_frac * total_steps))) if warmup_frac > 0 else 0

    def f(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        progress = (step - warm) / max(1, total_steps - warm)
        return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))

    return f


@contextmanager
def _seeded(seed: int, device: torch.device):
    # Seed torch (dropout etc.) without clobbering the caller's global RNG state.
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(seed)
        yield


def n_model_actions(model: nn.Module, episode: EpisodeArrays, device: torch.device) -> int:
    """The size A of the model's action head, read from one forward pass."""
    was_training = model.training
    model.eval()
    with torch.no_grad():
        logits, _ = model(GateBatch.from_episodes([episode]).to(device))
    model.train(was_training)
    return int(logits.shape[-1])


def _pad(arrays: Sequence[np.ndarray], length: int, dtype, fill=0) -> torch.Tensor:
    out = np.full((len(arrays), length), fill, dtype=dtype)
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a
    return torch.from_numpy(out)


def train_sft(model: nn.Module, episodes: Sequence[EpisodeArrays], cfg: SFTConfig, *, progress: bool = False
              ) -> SFTStats:
    """Train ``model`` in place on the labelled episodes (typically ``best_schedule_labels(rollouts)``).

    Labels are the applied ``action`` per frame; frame 0, forced frames and padding are masked.

    Args:
        model: a gate with ``forward(GateBatch) -> (logits [B, T, A], values [B, T])``.
        episodes: label episodes.
        cfg: hyper-parameters.
        progress: show a tqdm bar over epochs.

    Returns:
        Per-epoch loss / accuracy curves and the class weights used.
    """
    if not episodes:
        raise ValueError("train_sft needs at least one labelled episode")
    device = next(model.parameters()).device
    labels = [np.asarray(e.action, dtype=np.int64) for e in episodes]
    masks = [label_mask(e) for e in episodes]
    n_steps = int(sum(m.sum() for m in masks))
    if n_steps == 0:
        raise ValueError("train_sft: no labelled steps (every frame is frame 0 or forced)")

    stats = SFTStats(n_steps=n_steps)
    n_batches = math.ceil(len(episodes) / cfg.batch_size)
    rng = np.random.default_rng(cfg.seed)
    with _seeded(cfg.seed, device):
        # BOILERPLATE: optimiser, schedule, class weights (the class count comes from the model's head).
        opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, cosine_warmup(cfg.epochs * n_batches, cfg.warmup_frac))
        n_actions = n_model_actions(model, episodes[0], device)
        counts = np.bincount(np.concatenate([lab[mk] for lab, mk in zip(labels, masks)]), minlength=n_actions)
        if counts.shape[0] > n_actions:
            raise ValueError(f"labels reach action {counts.shape[0] - 1} but the model has {n_actions} actions")
        w = class_weights(counts, cfg.class_balance, cfg.class_balance_power)
        stats.class_counts, stats.class_weights = counts.tolist(), w.tolist()
        weights_t = torch.as_tensor(w, dtype=torch.float32, device=device)
        epochs = range(cfg.epochs)
        if progress:
            from tqdm.auto import tqdm

            epochs = tqdm(epochs, desc="sft", unit="epoch")
        model.train()
        for _ in epochs:
            order = rng.permutation(len(episodes))
            loss_sum, w_sum = 0.0, 0.0
            correct, total = np.zeros(n_actions), np.zeros(n_actions)
            for b in range(n_batches):
                idx = order[b * cfg.batch_size : (b + 1) * cfg.batch_size]
                batch = GateBatch.from_episodes([episodes[i] for i in idx]).to(device)
                t = batch.valid.shape[1]
                y = _pad([labels[i] for i in idx], t, np.int64).to(device)
                m = _pad([masks[i] for i in idx], t, bool, False).to(device) & batch.valid
                logits, _ = model(batch)

                # ALGO LOGIC: weighted, smoothed CE on labelled frames only.
                loss = smoothed_cross_entropy(logits, y, weights_t, m, cfg.label_smoothing)
                if m.any():
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                    opt.step()
                sched.step()

                # BOILERPLATE: epoch statistics.
                with torch.no_grad():
                    bw = float((weights_t[y] * m.float()).sum())
                    loss_sum += float(loss) * bw
                    w_sum += bw
                    yy, hit = y[m].cpu().numpy(), (logits.argmax(-1) == y)[m].cpu().numpy()
                    total += np.bincount(yy, minlength=n_actions)
                    correct += np.bincount(yy, weights=hit.astype(np.float64), minlength=n_actions)
            stats.loss.append(loss_sum / max(w_sum, 1e-12))
            stats.accuracy.append(float(correct.sum() / max(total.sum(), 1)))
            with np.errstate(invalid="ignore", divide="ignore"):
                stats.class_accuracy.append((correct / total).tolist())
            stats.lr.append(float(opt.param_groups[0]["lr"]))
            if progress:
                epochs.set_postfix(loss=f"{stats.loss[-1]:.4f}", acc=f"{stats.accuracy[-1]:.3f}")
    return stats
