import copy

import numpy as np
import pytest
import torch

from asscg.core.actions import QCD
from asscg.core.gate import GateConfig, GateNetwork
from asscg.core.records import EpisodeArrays
from asscg.core.train.sft import SFTConfig, best_schedule_labels, class_weights, smoothed_cross_entropy, train_sft

D, N, G = 8, 3, 4



def episode(action, tokens=None, *, scene="s0", policy="every_1", score=50.0, forced=None):
    action = np.asarray(action, np.int64)
    t = action.shape[0]
    return EpisodeArrays(
        episode_id=f"{scene}/{policy}/0", scene_id=scene, scenario_type="toy", split="train", policy=policy,
        rollout=0, seed=0, score=score, failed=False,
        tokens=np.zeros((t, N, D), np.float32) if tokens is None else tokens.astype(np.float32),
        mask=np.ones((t, N), bool), buffer=np.ones((t, G), np.float32), dt=np.arange(t, dtype=np.int32),
        cues=np.zeros((t, 0), np.float32), action=action, proposed=action.copy(),
        forced=np.zeros(t, bool) if forced is None else np.asarray(forced, bool),
        log_prob=np.zeros(t, np.float32), h_norm=np.zeros(t, np.float32), temperature=np.ones(t, np.float32),
        epsilon=np.zeros(t, np.float32), potentials=np.zeros(t + 1, np.float32),
    )


def gate(backbone="mlp", n_actions=3, seed=0):
    torch.manual_seed(seed)
    return GateNetwork(GateConfig(backbone=backbone, d_model=32, n_layers=2, head_size=16, pool_hidden=16),
                       token_dim=D, guidance_dim=G, cue_dim=0, n_actions=n_actions)


def labelled_set(n_eps=24, t=20, seed=0):
    """Each frame's label is readable from its tokens; CACHE dominates (about 70 %)."""
    rng = np.random.default_rng(seed)
    eps = []
    for i in range(n_eps):
        y = rng.choice(3, size=t, p=[0.15, 0.7, 0.15])
        y[0] = QCD.QUERY
        tok = rng.normal(0, 0.5, size=(t, N, D))
        tok[np.arange(t), :, y] += 1.0
        eps.append(episode(y, tok, scene=f"s{i}"))
    return eps


def test_best_schedule_labels_tie_breaks():
    a = episode([0, 0, 0], scene="x", policy="every_1", score=70.0)
    b = episode([0, 1, 1], scene="x", policy="every_3", score=70.0)  # same score, fewer queries -> wins
    c = episode([0, 2, 2], scene="x", policy="never", score=60.0)
    d = episode([0, 1, 1], scene="y", policy="every_5", score=40.0)
    e = episode([0, 1, 1], scene="y", policy="every_10", score=40.0)  # full tie -> policy name order
    best = best_schedule_labels([a, c, b, d, e])
    assert [(x.scene_id, x.policy) for x in best] == [("x", "every_3"), ("y", "every_10")]


def test_class_weights():
    w = class_weights(np.array([10, 70, 20]))
    np.testing.assert_allclose(w, [100 / 30, 100 / 210, 100 / 60])
    assert np.dot(w, [10, 70, 20]) / 100 == pytest.approx(1.0)
    np.testing.assert_allclose(class_weights(np.array([0, 5, 5])), [0.0, 1.0, 1.0])
    np.testing.assert_allclose(class_weights(np.array([10, 70, 20]), balance=False), [1, 1, 1])
    sqrt = class_weights(np.array([10, 40, 0]), power=0.5)  # n^-1/2: [1/sqrt(10), 1/sqrt(40)] -> ratio 2
    np.testing.assert_allclose(sqrt[0] / sqrt[1], 2.0)
    assert sqrt[2] == 0 and np.isclose((np.array([10, 40]) * sqrt[:2]).sum() / 50, 1.0)  # weighted mean 1
    np.testing.assert_allclose(class_weights(np.array([10, 70, 20]), power=0.0), [1, 1, 1])
    with pytest.raises(ValueError, match="class_balance_power"):
        SFTConfig(class_balance_power=2.0)


def test_smoothed_cross_entropy_masks_and_weights():
    logits = torch.tensor([[[2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [9.0, -9.0, 0.0]]])
    y = torch.tensor([[0, 1, 1]])
    mask = torch.tensor([[True, True, False]])
    w = torch.tensor([2.0, 1.0, 1.0])
    logp = torch.log_softmax(logits, -1)[0]
    per = [-(0.9 * logp[i, y[0, i]] + 0.1 * logp[i].mean()) for i in range(2)]
    expected = (2.0 * per[0] + 1.0 * per[1]) / 3.0
    got = smoothed_cross_entropy(logits, y, w, mask, 0.1)
    assert float(got) == pytest.approx(float(expected), rel=1e-5)


def test_sft_config_validation():
    with pytest.raises(ValueError, match="label_smoothing"):
        SFTConfig(label_smoothing=1.0)
    with pytest.raises(ValueError, match="epochs"):
        SFTConfig(epochs=0)


def test_sft_learns_and_balances():
    eps = labelled_set()
    model = gate()
    stats = train_sft(model, eps, SFTConfig(epochs=15, batch_size=8))  # paper optimiser defaults
    assert stats.accuracy[0] < 0.9 < stats.accuracy[-1]
    assert all(a > 0.8 for a in stats.class_accuracy[-1])
    assert stats.loss[-1] < stats.loss[0]
    counts = np.array(stats.class_counts)
    assert counts.sum() == stats.n_steps == 24 * 19  # frame 0 masked
    w = np.array(stats.class_weights)
    assert w[1] < 1.0 < min(w[0], w[2])  # the dominant CACHE class is down-weighted
    assert stats.lr[-1] < 1e-6  # cosine decays to 0
    unbalanced = train_sft(gate(), eps[:4], SFTConfig(epochs=1, batch_size=4, class_balance=False))
    assert unbalanced.class_weights == [1.0, 1.0, 1.0]


def test_sft_masks_forced_frames_and_is_deterministic():
    eps = labelled_set(n_eps=6, t=12, seed=1)
    eps[0].forced[3:6] = True
    cfg = SFTConfig(epochs=2, batch_size=4, seed=7)
    m0 = gate("rwkv7")
    m1, m2 = copy.deepcopy(m0), copy.deepcopy(m0)
    s1 = train_sft(m1, eps, cfg)
    s2 = train_sft(m2, eps, cfg)
    assert s1.n_steps == 6 * 11 - 3
    assert s1.loss == s2.loss and s1.accuracy == s2.accuracy
    for p1, p2 in zip(m1.parameters(), m2.parameters()):
        assert torch.equal(p1, p2)
    s3 = train_sft(copy.deepcopy(m0), eps, SFTConfig(epochs=2, batch_size=4, seed=8))
    assert s3.loss != s1.loss  # the seed drives the shuffling


def test_best_schedule_labels_null_last_and_uninformative_scenes():
    never = episode([2, 2, 2], scene="x", policy="never", score=80.0)
    sparse = episode([0, 1, 1], scene="x", policy="every_100", score=80.0)
    dense = episode([0, 0, 0], scene="x", policy="every_1", score=80.0)
    # the plain tie-break takes the fewest queries: Never, i.e. DROP on every labelled frame
    assert best_schedule_labels([dense, sparse, never])[0].policy == "never"
    # null last: a tie with Never does not say the guidance harmed; the sparsest schedule that keeps it wins
    assert best_schedule_labels([dense, sparse, never], null_action=2)[0].policy == "every_100"
    # Never strictly best still labels DROP
    worse = episode([0, 1, 1], scene="x", policy="every_100", score=79.0)
    assert best_schedule_labels([worse, never], null_action=2)[0].policy == "never"
    flat = [episode([0, 1, 1], scene="y", policy=p, score=0.0) for p in ("every_5", "never")]
    kept = best_schedule_labels([dense, sparse, never, worse, *flat], null_action=2, skip_uninformative=True)
    assert [x.scene_id for x in kept] == ["x"]
    assert [x.scene_id for x in best_schedule_labels([dense, *flat])] == ["x", "y"]


def test_best_schedule_labels_more_calls_on_tie():
    never = episode([2, 2, 2], scene="x", policy="never", score=80.0)
    sparse = episode([0, 1, 1], scene="x", policy="every_100", score=80.0)
    dense = episode([0, 0, 0], scene="x", policy="every_1", score=80.0)
    assert best_schedule_labels([never, sparse, dense], tie_break="more_calls")[0].policy == "every_1"
    better = episode([0, 1, 1], scene="x", policy="every_3", score=81.0)  # a strictly higher score still wins
    assert best_schedule_labels([never, dense, better], tie_break="more_calls")[0].policy == "every_3"
    with pytest.raises(ValueError, match="tie_break"):
        SFTConfig(tie_break="random")
