import math

import numpy as np
import pytest

from asscg.core.sampling import (
    BehaviourConfig,
    behaviour_distribution,
    greedy_action,
    normalized_entropy,
    sample_action,
)

CFG = BehaviourConfig()


def test_config_validation():
    with pytest.raises(ValueError, match="t_low"):
        BehaviourConfig(t_low=2.0, t_high=1.0)
    with pytest.raises(ValueError, match="eps_low"):
        BehaviourConfig(eps_low=0.5, eps_high=0.1)
    with pytest.raises(ValueError, match="alpha"):
        BehaviourConfig(alpha=0.0)


def test_normalized_entropy():
    assert normalized_entropy([1.0, 0.0, 0.0]) == 0.0
    assert normalized_entropy([1 / 3] * 3) == pytest.approx(1.0)
    assert normalized_entropy([0.5, 0.5]) == pytest.approx(1.0)
    assert normalized_entropy([1.0]) == 0.0


def test_confident_state_uses_low_temperature_and_epsilon():
    p, h, t, eps = behaviour_distribution(np.array([1000.0, 0.0, 0.0]), CFG)
    assert h == 0.0 and t == pytest.approx(0.9) and eps == pytest.approx(0.02)
    np.testing.assert_allclose(p, [0.98 + 0.02 / 3, 0.02 / 3, 0.02 / 3])


def test_uncertain_state_uses_high_temperature_and_epsilon():
    p, h, t, eps = behaviour_distribution(np.zeros(3), CFG)
    assert h == pytest.approx(1.0) and t == pytest.approx(1.6) and eps == pytest.approx(0.12)
    np.testing.assert_allclose(p, [1 / 3] * 3)


def test_intermediate_state_matches_eq_2_3():
    logits = np.array([1.0, 0.0, -0.5])
    p0 = np.exp(logits) / np.exp(logits).sum()
    h = -(p0 * np.log(p0)).sum() / math.log(3)
    t = 0.9 + 0.7 * h
    eps = 0.02 + 0.10 * h
    pt = np.exp(logits / t) / np.exp(logits / t).sum()
    p, h_got, t_got, eps_got = behaviour_distribution(logits, CFG)
    assert (h_got, t_got, eps_got) == pytest.approx((h, t, eps))
    np.testing.assert_allclose(p, (1 - eps) * pt + eps / 3)
    assert p.sum() == pytest.approx(1.0)


def test_allowed_mask_restricts_support_and_normaliser():
    p, h, _, eps = behaviour_distribution(np.array([0.3, 5.0, 0.3]), CFG, allowed=np.array([True, False, True]))
    assert p[1] == 0.0 and h == pytest.approx(1.0)  # two equal logits over two allowed actions
    np.testing.assert_allclose(p[[0, 2]], [0.5, 0.5])
    only = behaviour_distribution(np.array([0.0, 5.0, 1.0]), CFG, allowed=np.array([True, False, False]))[0]
    np.testing.assert_allclose(only, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        behaviour_distribution(np.zeros(3), CFG, allowed=np.zeros(3, bool))


def test_sample_log_prob_is_log_p_mix():
    rng = np.random.default_rng(0)
    logits = np.array([0.7, -0.2, 0.1])
    p, *_ = behaviour_distribution(logits, CFG)
    for _ in range(20):
        s = sample_action(logits, CFG, rng)
        assert s.log_prob == pytest.approx(math.log(p[s.action]))
        np.testing.assert_allclose(s.probs, p)


def test_sampling_frequencies_match_p_mix():
    rng = np.random.default_rng(123)
    logits = np.array([1.5, 0.0, -1.0])
    p, *_ = behaviour_distribution(logits, CFG)
    n = 20000
    counts = np.bincount([sample_action(logits, CFG, rng).action for _ in range(n)], minlength=3)
    np.testing.assert_allclose(counts / n, p, atol=0.01)
    # a disallowed action is never drawn
    allowed = np.array([False, True, True])
    drawn = {sample_action(logits, CFG, rng, allowed).action for _ in range(2000)}
    assert drawn == {1, 2}


def test_greedy_action():
    assert greedy_action(np.array([0.1, 2.0, 0.5])) == 1
    assert greedy_action(np.array([0.1, 2.0, 0.5]), allowed=np.array([True, False, True])) == 2
