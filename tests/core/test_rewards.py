import numpy as np
import pytest

from asscg.core.rewards import discounted_returns, shaped_rewards


def test_shaped_rewards_hand_computed():
    phi = np.array([0.1, 0.3, 0.2, 0.5])
    cost = np.array([True, False, True])
    r = shaped_rewards(phi, cost, gamma=0.9, lambda_call=0.01, terminal=0.25)
    expected = [0.9 * 0.3 - 0.1 - 0.01, 0.9 * 0.2 - 0.3, 0.9 * 0.5 - 0.2 - 0.01 + 0.25]
    np.testing.assert_allclose(r, expected)


def test_shaped_rewards_telescope():
    rng = np.random.default_rng(0)
    phi = rng.random(11)
    r = shaped_rewards(phi, np.zeros(10, bool), gamma=1.0, lambda_call=0.0, terminal=0.3)
    assert r.sum() == pytest.approx(phi[-1] - phi[0] + 0.3)


def test_query_cost():
    phi = np.zeros(6)
    cost = np.array([1, 0, 1, 1, 0], bool)
    r = shaped_rewards(phi, cost, gamma=0.99, lambda_call=0.001)
    np.testing.assert_allclose(r, -0.001 * cost)
    assert r.sum() == pytest.approx(-0.003)


def test_one_shot_case():
    r = shaped_rewards(np.array([0.0, 0.8]), np.array([True]), gamma=0.99, lambda_call=0.05)
    np.testing.assert_allclose(r, [0.99 * 0.8 - 0.05])


def test_discounted_returns():
    np.testing.assert_allclose(discounted_returns([1.0, 0.0, 2.0], 0.5), [1.5, 1.0, 2.0])


def test_validation():
    with pytest.raises(ValueError, match="lambda_call"):
        shaped_rewards(np.zeros(3), np.zeros(2, bool), gamma=0.99, lambda_call=-0.1)
    with pytest.raises(ValueError, match="potentials"):
        shaped_rewards(np.zeros(3), np.zeros(3, bool), gamma=0.99, lambda_call=0.0)
    with pytest.raises(ValueError, match="gamma"):
        shaped_rewards(np.zeros(3), np.zeros(2, bool), gamma=1.5, lambda_call=0.0)
    with pytest.raises(ValueError, match="gamma"):
        discounted_returns([1.0], -0.1)
