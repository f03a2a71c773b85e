import copy
import math

import numpy as np
import pytest
import torch

from asscg.core.actions import QCD, Binary
from asscg.core.gate import GateConfig, GateNetwork
from asscg.core.gate_io import GateBatch
from asscg.core.records import EpisodeArrays
from asscg.core.sampling import BehaviourConfig, sample_action
from asscg.core.train.rl import (
    RLConfig,
    clipped_policy_objective,
    compute_gae,
    entropy,
    global_scale,
    group_advantages,
    kl_k3,
    train_rl,
)

D, N, G = 8, 3, 4



# --------------------------------------------------------------------------- pure functions


def test_compute_gae_hand_computed():
    # delta = [1 + .9*1 - .5, 0 + .9*.2 - 1, 2 - .2] = [1.4, -0.82, 1.8]; gamma*lam = 0.72
    adv, ret = compute_gae([1.0, 0.0, 2.0], [0.5, 1.0, 0.2], gamma=0.9, lam=0.8)
    np.testing.assert_allclose(adv, [1.4 + 0.72 * 0.476, -0.82 + 0.72 * 1.8, 1.8])
    np.testing.assert_allclose(ret, adv + [0.5, 1.0, 0.2])
    adv_b, _ = compute_gae([1.0], [0.5], gamma=0.9, lam=0.8, last_value=2.0)  # bootstrap
    np.testing.assert_allclose(adv_b, [1.0 + 1.8 - 0.5])
    with pytest.raises(ValueError):
        compute_gae([1.0, 2.0], [0.0], gamma=0.9, lam=0.8)


def test_group_advantages_2x3():
    r = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 5.0]])
    # column means [2, 2, 4], population stds [1, 0, 1]
    np.testing.assert_allclose(group_advantages(r), [[-1, 0, -1], [1, 0, 1]], atol=1e-6)
    valid = np.array([[True, True, True], [True, True, False]])
    np.testing.assert_allclose(group_advantages(r, valid), [[-1, 0, 0], [1, 0, 0]], atol=1e-6)
    np.testing.assert_array_equal(group_advantages(np.array([[3.0, 1.0]])), [[0.0, 0.0]])  # group of one


def test_global_scale_keeps_how_much_groups_differ():
    # Two scenes: rollouts differ by 0.2 in one, by 2.0 in the other. Per-group std gives both +-1;
    # centring + one pooled RMS keeps the 1 : 10 ratio.
    small = np.array([[0.4], [0.6]])
    big = np.array([[0.0], [2.0]])
    np.testing.assert_allclose(group_advantages(small), [[-1], [1]], atol=1e-6)
    np.testing.assert_allclose(group_advantages(big), [[-1], [1]], atol=1e-6)
    centred = [group_advantages(small, scale=False), group_advantages(big, scale=False)]
    np.testing.assert_allclose(centred[0], [[-0.1], [0.1]])
    # pooled RMS of the non-zero entries sqrt((4 * 0.01 ... ) -> sqrt((2 * 0.01 + 2 * 1) / 4) = sqrt(0.505)
    rms = math.sqrt(0.505)
    a, b = global_scale(centred)
    np.testing.assert_allclose(a, [[-0.1 / rms], [0.1 / rms]], rtol=1e-6)
    np.testing.assert_allclose(b, [[-1 / rms], [1 / rms]], rtol=1e-6)
    assert [x.tolist() for x in global_scale([np.zeros((2, 1))])] == [[[0.0], [0.0]]]
    with pytest.raises(ValueError, match="group_scale"):
        RLConfig(group_scale="batch")


def _obj(rho, adv, clip=0.2, rho_max=10.0):
    logp_b = torch.tensor([math.log(0.1)])
    logp = (logp_b + math.log(rho)).requires_grad_(True)
    o = clipped_policy_objective(logp, logp_b, torch.tensor([float(adv)]), clip=clip, rho_max=rho_max)
    o.sum().backward()
    return float(o.detach()), float(logp.grad)


@pytest.mark.parametrize(
    "rho, adv, value, grad",
    [
        (1.1, 1.0, 1.1, 1.1),  # inside the clip range: rho * A, d/dlogp = rho * A
        (1.5, 1.0, 1.2, 0.0),  # above, A > 0: clipped at 1 + eps, no gradient
        (1.5, -1.0, -1.5, -1.5),  # above, A < 0: the pessimistic unclipped term
        (0.5, 1.0, 0.5, 0.5),  # below, A > 0: unclipped
        (0.5, -1.0, -0.8, 0.0),  # below, A < 0: clipped at 1 - eps
        (20.0, -1.0, -10.0, 0.0),  # rho truncated at rho_max
        (20.0, 1.0, 1.2, 0.0),
    ],
)
def test_clipped_policy_objective(rho, adv, value, grad):
    v, g = _obj(rho, adv)
    assert v == pytest.approx(value, rel=1e-5)
    assert g == pytest.approx(grad, rel=1e-5, abs=1e-7)


def test_kl_k3_and_entropy():
    lp = torch.log(torch.tensor([0.5, 0.2]))
    np.testing.assert_allclose(kl_k3(lp, lp).numpy(), [0.0, 0.0], atol=1e-7)
    k = float(kl_k3(torch.log(torch.tensor(0.5)), torch.log(torch.tensor(0.25))))
    assert k == pytest.approx(0.5 - math.log(0.5) - 1.0, rel=1e-5) and k > 0
    assert float(kl_k3(torch.log(torch.tensor(0.25)), torch.log(torch.tensor(0.5)))) > 0
    assert float(entropy(torch.zeros(3))) == pytest.approx(math.log(3))
    assert float(entropy(torch.tensor([50.0, 0.0]))) == pytest.approx(0.0, abs=1e-6)


def test_rl_config_validation():
    with pytest.raises(ValueError, match="lambda_call"):
        RLConfig(lambda_call=-0.001)
    with pytest.raises(ValueError, match="algo"):
        RLConfig(algo="sac")
    with pytest.raises(ValueError, match="advantage"):
        RLConfig(advantage="td")


# --------------------------------------------------------------------------- training loop


def gate(n_actions, backbone="mlp", seed=0):
    torch.manual_seed(seed)
    cfg = GateConfig(backbone=backbone, d_model=32, n_layers=2, head_size=16, pool_hidden=16)
    return GateNetwork(cfg, token_dim=D, guidance_dim=G, cue_dim=0, n_actions=n_actions)


def logged(tokens, proposed, action, log_prob, forced, scene, rollout, potentials, terminal=0.0):
    t = len(action)
    return EpisodeArrays(
        episode_id=f"{scene}/behaviour/{rollout}", scene_id=scene, scenario_type="toy", split="train",
        policy="behaviour", rollout=rollout, seed=rollout, score=0.0, failed=False,
        tokens=tokens.astype(np.float32), mask=np.ones((t, N), bool), buffer=np.ones((t, G), np.float32),
        dt=np.arange(t, dtype=np.int32), cues=np.zeros((t, 0), np.float32),
        action=np.asarray(action, np.int64), proposed=np.asarray(proposed, np.int64),
        forced=np.asarray(forced, bool), log_prob=np.asarray(log_prob, np.float32),
        h_norm=np.zeros(t, np.float32), temperature=np.ones(t, np.float32), epsilon=np.zeros(t, np.float32),
        potentials=np.asarray(potentials, np.float32), terminal=terminal,
    )


@torch.no_grad()
def probs(model, episodes):
    model.eval()
    logits, _ = model(GateBatch.from_episodes(episodes))
    return torch.softmax(logits, -1).numpy()


def bandit(reference, n_scenes=4, rollouts=10, seed=0):
    """One-shot binary bandit: SLOW scores 80, FAST 20 (potentials [0, score/100]); behaviour-sampled logs."""
    rng = np.random.default_rng(seed)
    eps = []
    for s in range(n_scenes):
        tok = rng.normal(size=(1, N, D))
        stub = logged(tok, [0], [0], [0.0], [False], f"s{s}", 0, [0.0, 0.0])
        logits = probs_logits(reference, stub)
        for r in range(rollouts):
            a = sample_action(logits, BehaviourConfig(), rng)
            score = (80.0 if a.action == Binary.SLOW else 20.0) + rng.normal(0, 2)
            eps.append(logged(tok, [a.action], [a.action], [a.log_prob], [False], f"s{s}", r, [0.0, score / 100]))
    return eps


@torch.no_grad()
def probs_logits(model, ep):
    model.eval()
    return model(GateBatch.from_episodes([ep]))[0][0, 0].double().numpy()


@pytest.mark.parametrize("algo,group_scale", [("grpo", "group"), ("ppo", "group"), ("grpo", "global")])
def test_bandit_increases_better_action(algo, group_scale):
    reference = gate(2)
    model = copy.deepcopy(reference)
    eps = bandit(reference)
    before = probs(model, eps)[:, 0, Binary.SLOW]
    cfg = RLConfig(algo=algo, lr=3e-3, epochs=8, batch_episodes=8, lambda_call=0.01, group_scale=group_scale)
    stats = train_rl(model, reference, eps, cfg, cost_action=Binary.SLOW)
    after = probs(model, eps)[:, 0, Binary.SLOW]
    assert np.all(after > before + 0.05), (before, after)
    assert stats.n_train_steps == len(eps) and stats.n_groups == 4 and len(stats.history) == 8
    keys = {"losses/policy_loss", "losses/value_loss", "losses/entropy", "losses/approx_kl", "losses/clipfrac",
            "losses/kl_ref", "charts/mean_return"}
    assert keys <= set(stats.last)
    assert ("losses/explained_variance" in stats.last) == (algo == "ppo")
    assert stats.last["losses/kl_ref"] > 0 and stats.last["losses/approx_kl"] > 0
    # the reference stays frozen
    for p, q in zip(reference.parameters(), gate(2).parameters()):
        assert torch.equal(p, q)
    assert not reference.training


def qcd_logs(n_scenes=2, rollouts=3, t=6, seed=0, all_forced=False):
    rng = np.random.default_rng(seed)
    eps = []
    for s in range(n_scenes):
        tok = rng.normal(size=(t, N, D))
        for r in range(rollouts):
            proposed = rng.integers(0, 3, size=t)
            proposed[0] = QCD.QUERY
            logp = np.log(rng.uniform(0.2, 0.6, size=t))
            logp[0] = 0.0  # frame 0: QUERY was the only allowed action
            forced = np.ones(t, bool) if all_forced else rng.random(t) < 0.3
            action = np.where(forced, QCD.QUERY, proposed)
            phi = np.cumsum(rng.normal(0, 0.05, size=t + 1))
            eps.append(logged(tok, proposed, action, logp, forced, f"s{s}", r, phi, terminal=0.3))
    return eps


@pytest.mark.parametrize("algo", ["grpo", "ppo"])
def test_all_forced_steps_give_no_update(algo):
    reference = gate(3)
    model = copy.deepcopy(reference)
    stats = train_rl(model, reference, qcd_logs(all_forced=True), RLConfig(algo=algo, lr=1e-2, epochs=2))
    assert stats.n_train_steps == 0
    for p, q in zip(model.parameters(), reference.parameters()):
        assert torch.equal(p, q)


@pytest.mark.parametrize("algo,advantage", [("grpo", "return_to_go"), ("grpo", "outcome"), ("ppo", "return_to_go")])
def test_forced_and_deterministic_frames_do_not_contribute(algo, advantage):
    eps = qcd_logs()
    n_expected = sum(int((~e.forced[1:]).sum()) for e in eps)  # frame 0 has log b = 0: excluded
    altered = copy.deepcopy(eps)
    for e in altered:  # garbage on the excluded frames must not matter
        e.proposed[e.forced] = QCD.DROP
        e.proposed[0] = QCD.CACHE
        e.log_prob[e.forced] = -5.0
    reference = gate(3, backbone="rwkv7")
    cfg = RLConfig(algo=algo, advantage=advantage, lr=1e-2, epochs=2, batch_episodes=4)
    m1, m2 = copy.deepcopy(reference), copy.deepcopy(reference)
    s1 = train_rl(m1, reference, eps, cfg)
    s2 = train_rl(m2, reference, altered, cfg)
    assert s1.n_train_steps == n_expected
    assert s1.history == s2.history
    for p, q in zip(m1.parameters(), m2.parameters()):
        assert torch.equal(p, q)


def test_rl_rejects_model_as_its_own_reference():
    model = gate(3)
    with pytest.raises(ValueError, match="reference_model"):
        train_rl(model, model, qcd_logs(), RLConfig())


def test_query_cost_lowers_query_rate():
    """QCD episodes whose only reward is the call cost: GRPO learns to QUERY less after the forced frame 0."""
    rng = np.random.default_rng(0)
    reference, t = gate(3), 8
    eps = []
    for s in range(3):
        tok = rng.normal(size=(t, N, D))
        stub = logged(tok, np.zeros(t), np.zeros(t), np.zeros(t), np.zeros(t, bool), f"s{s}", 0, np.zeros(t + 1))
        with torch.no_grad():
            logits = reference.eval()(GateBatch.from_episodes([stub]))[0][0].double().numpy()
        for r in range(8):
            draws = [sample_action(logits[k], BehaviourConfig(), rng, None if k else np.array([1, 0, 0], bool))
                     for k in range(t)]
            prop = [d.action for d in draws]
            eps.append(logged(tok, prop, prop, [d.log_prob for d in draws], np.zeros(t, bool), f"s{s}", r,
                              np.zeros(t + 1)))
    model = copy.deepcopy(reference)
    before = probs(model, eps)[:, 1:, QCD.QUERY].mean()
    stats = train_rl(model, reference, eps, RLConfig(lr=3e-3, epochs=6, batch_episodes=8, lambda_call=0.05))
    assert stats.n_train_steps == len(eps) * (t - 1)  # frame 0 had a single allowed action
    assert probs(model, eps)[:, 1:, QCD.QUERY].mean() < before - 0.05
