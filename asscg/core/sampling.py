"""The behaviour policy used to collect RL data: entropy-shaped temperature plus epsilon-mixing (paper eq. 2-3).

For a state s with gate logits l over the allowed actions (k of them),

    p        = softmax(l)
    H_norm   = H(p) / log k                                       in [0, 1]
    T        = T_low + (T_high - T_low) * H_norm ** alpha
    eps      = eps_low + (eps_high - eps_low) * H_norm ** alpha
    p_mix    = (1 - eps) * softmax(l / T) + eps / k

and the proposed action is drawn from Cat(p_mix). A confident gate (H_norm near 0) is sampled almost
greedily; an uncertain one is flattened further and mixed with more uniform noise. ``log p_mix(a)`` is the
behaviour log-probability that offline RL uses for its importance ratio.

Actions the buffer would not allow (e.g. CACHE on an empty buffer) can be excluded with ``allowed``; the
entropy, its normaliser ``log k`` and the uniform component are then taken over the allowed actions only.

These functions run once per frame per episode on tiny arrays (A = 2 or 3), so they are plain numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BehaviourConfig:
    """Behaviour-policy hyper-parameters (paper defaults).

    Attributes:
        t_low, t_high: temperature at H_norm = 0 and H_norm = 1 (0 < t_low <= t_high).
        eps_low, eps_high: uniform-mixing weight at H_norm = 0 and H_norm = 1 (0 <= eps_low <= eps_high <= 1).
        alpha: exponent on H_norm (> 0); 1 interpolates linearly.
    """

    t_low: float = 0.9
    t_high: float = 1.6
    eps_low: float = 0.02
    eps_high: float = 0.12
    alpha: float = 1.0

    def __post_init__(self):
        if not (0.0 < self.t_low <= self.t_high and math.isfinite(self.t_high)):
            raise ValueError(f"BehaviourConfig needs 0 < t_low <= t_high < inf, got t_low={self.t_low}, "
                             f"t_high={self.t_high}")
        if not (0.0 <= self.eps_low <= self.eps_high <= 1.0):
            raise ValueError(f"BehaviourConfig needs 0 <= eps_low <= eps_high <= 1, got eps_low={self.eps_low}, "
                             f"eps_high={self.eps_high}")
        if not (self.alpha > 0.0 and math.isfinite(self.alpha)):
            raise ValueError(f"BehaviourConfig.alpha must be a positive finite number, got {self.alpha}")


@dataclass(frozen=True)
class SampledAction:
    """One behaviour-policy draw.

    Attributes:
        action: the sampled action id.
        log_prob: log p_mix(action), the behaviour log-probability to log.
        probs: p_mix over all A actions (0 for disallowed ones).
        h_norm, temperature, epsilon: the state's H_norm, T(s) and eps(s).
    """

    action: int
    log_prob: float
    probs: tuple[float, ...]
    h_norm: float
    temperature: float
    epsilon: float


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max())
    return e / e.sum()


def normalized_entropy(probs) -> float:
    """Entropy of a distribution divided by ``log(len(probs))``, in [0, 1] (0 for a single action).

    Zero probabilities contribute nothing (0 log 0 = 0); pass only the allowed actions' probabilities.
    """
    p = np.asarray(probs, dtype=np.float64)
    k = p.shape[-1]
    if k < 2:
        return 0.0
    nz = p[p > 0]
    h = -float(np.dot(nz, np.log(nz)))
    return min(max(h / math.log(k), 0.0), 1.0)


def _allowed_index(n_actions: int, allowed) -> np.ndarray | None:
    if allowed is None:
        return None
    allowed = np.asarray(allowed, dtype=bool)
    if allowed.shape != (n_actions,):
        raise ValueError(f"allowed must have shape ({n_actions},), got {allowed.shape}")
    if allowed.all():
        return None
    idx = np.flatnonzero(allowed)
    if idx.size == 0:
        raise ValueError("allowed must permit at least one action")
    return idx


def behaviour_distribution(logits, cfg: BehaviourConfig, allowed=None) -> tuple[np.ndarray, float, float, float]:
    """The behaviour distribution of one state (paper eq. 2-3).

    Args:
        logits: [A] gate logits.
        cfg: behaviour hyper-parameters.
        allowed: optional [A] bool; disallowed actions get probability 0 and do not count in ``log k``.

    Returns:
        (p_mix [A] float64, h_norm, temperature, epsilon).
    """
    z = np.asarray(logits, dtype=np.float64)
    if z.ndim != 1:
        raise ValueError(f"logits must be 1-D [A], got shape {z.shape}")
    idx = _allowed_index(z.shape[0], allowed)
    za = z if idx is None else z[idx]
    k = za.shape[0]
    h = normalized_entropy(_softmax(za))
    s = h**cfg.alpha
    temperature = cfg.t_low + (cfg.t_high - cfg.t_low) * s
    epsilon = cfg.eps_low + (cfg.eps_high - cfg.eps_low) * s
    mix = (1.0 - epsilon) * _softmax(za / temperature) + epsilon / k
    if idx is None:
        return mix, h, temperature, epsilon
    p = np.zeros_like(z)
    p[idx] = mix
    return p, h, temperature, epsilon


def sample_action(logits, cfg: BehaviourConfig, rng: np.random.Generator, allowed=None) -> SampledAction:
    """Draw a proposed action from the behaviour distribution of ``logits`` (see ``behaviour_distribution``)."""
    p, h, temperature, epsilon = behaviour_distribution(logits, cfg, allowed)
    cdf = np.cumsum(p)
    # side="right" never lands on a zero-probability (disallowed) action; u < 1 keeps the index in range.
    a = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
    return SampledAction(a, math.log(p[a]), tuple(p.tolist()), h, temperature, epsilon)


def greedy_action(logits, allowed=None) -> int:
    """The arg-max action over the allowed actions (evaluation-time choice)."""
    z = np.asarray(logits, dtype=np.float64)
    idx = _allowed_index(z.shape[-1], allowed)
    if idx is None:
        return int(np.argmax(z))
    return int(idx[np.argmax(z[idx])])
