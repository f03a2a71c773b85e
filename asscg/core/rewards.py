"""Per-step rewards for compute-aware RL: potential-based shaping plus a per-call cost (paper eq. for r_t).

Units: a benchmark's score lies in [0, 100]; rewards, potentials and the terminal settlement are in
**score / 100** units, so an episode's shaped return is on a [0, 1] scale and ``lambda_call = 0.001`` costs
0.1 score points per slow call.

    r_t = gamma * Phi_{t+1} - Phi_t - lambda_call * 1[cost_t]          t = 0 .. T-1
    r_{T-1} += terminal

Phi_t is the benchmark's potential (in the paper the normalised non-progress part of the nuPlan score, gated
by the multiplicative terms) before frame t, Phi_T the value after the last frame; ``terminal`` is the
settlement the potential does not carry (the paper's progress term (W - W_np)/W * Prog_T * G_T).

Telescoping: with gamma = 1 the shaping terms sum to Phi_T - Phi_0, so the undiscounted return is
``Phi_T - Phi_0 + terminal - lambda_call * n_calls``. Phi_0 does not depend on the policy, so the return
ranks episodes by their final score minus the compute cost (Ng et al. 1999: shaping with the return's own
gamma leaves optimal policies unchanged).
"""

from __future__ import annotations

import math

import numpy as np


def _check_gamma(gamma: float) -> None:
    if not (0.0 <= gamma <= 1.0):
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")


def shaped_rewards(potentials, cost_mask, *, gamma: float, lambda_call: float, terminal: float = 0.0) -> np.ndarray:
    """Potential-shaped per-step rewards of one episode.

    Args:
        potentials: [T+1] Phi_0 .. Phi_T (score / 100).
        cost_mask: [T] bool, True at steps that paid for a slow call (QUERY, or SLOW one-shot).
        gamma: discount in [0, 1], the same one the returns use.
        lambda_call: cost per call (score / 100), >= 0.
        terminal: settlement added to the last step (score / 100).

    Returns:
        [T] float64 rewards.
    """
    phi = np.asarray(potentials, dtype=np.float64)
    cost = np.asarray(cost_mask, dtype=bool)
    if cost.ndim != 1 or cost.shape[0] < 1:
        raise ValueError(f"cost_mask must be 1-D with at least one step, got shape {cost.shape}")
    if phi.shape != (cost.shape[0] + 1,):
        raise ValueError(f"potentials must have shape [T+1] = ({cost.shape[0] + 1},) for cost_mask of {cost.shape[0]} "
                         f"steps, got {phi.shape}")
    if not np.all(np.isfinite(phi)):
        raise ValueError("potentials must be finite")
    _check_gamma(gamma)
    if not (lambda_call >= 0.0 and math.isfinite(lambda_call)):
        raise ValueError(f"lambda_call must be a non-negative finite number, got {lambda_call}")
    if not math.isfinite(terminal):
        raise ValueError(f"terminal must be finite, got {terminal}")
    r = gamma * phi[1:] - phi[:-1] - lambda_call * cost
    r[-1] += terminal
    return r


def discounted_returns(rewards, gamma: float) -> np.ndarray:
    """Return-to-go ``G_t = sum_k gamma^k r_{t+k}`` of one episode ([T] -> [T] float64, same units)."""
    r = np.asarray(rewards, dtype=np.float64)
    if r.ndim != 1:
        raise ValueError(f"rewards must be 1-D [T], got shape {r.shape}")
    _check_gamma(gamma)
    out = np.empty_like(r)
    acc = 0.0
    for t in range(r.shape[0] - 1, -1, -1):
        acc = r[t] + gamma * acc
        out[t] = acc
    return out
