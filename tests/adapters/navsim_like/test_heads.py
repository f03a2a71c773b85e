"""Trajectory heads: k-means anchors, the truncated-diffusion head (deterministic inference, learns, checkpoint
round trip with its anchors), a branch checkpoint of another head or branch is refused."""

import numpy as np
import pytest
import torch

from asscg.adapters.navsim_like.models import BranchConfig, DiffusionHead, kmeans_anchors
from asscg.adapters.navsim_like.train_branch import build_branch, load_branch
from asscg.core.checkpoint import CheckpointMismatch, load_checkpoint, save_checkpoint


def _trajs(n=60, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(1, 9) * 0.5
    v = rng.choice([0.0, 0.5, 1.0], n)[:, None]  # three speed clusters (normalised units)
    lat = rng.choice([-0.2, 0.0, 0.2], n)[:, None]
    x = v * t / 4.0
    return np.stack([x, lat * t / 4.0, np.zeros_like(x)], -1).astype(np.float32)


def test_kmeans_anchors_are_deterministic_and_cover_the_clusters():
    tr = _trajs()
    a, b = kmeans_anchors(tr, 9), kmeans_anchors(tr, 9)
    assert a.shape == (9, 8, 3) and np.array_equal(a, b)
    d = np.linalg.norm(tr[:, None, :, :2] - a[None, :, :, :2], axis=-1).mean(-1).min(1)
    assert d.max() < 1e-5  # nine clusters, nine anchors: every trajectory sits on one


def test_bad_head_name_is_refused():
    with pytest.raises(ValueError, match="BranchConfig.head"):
        BranchConfig(head="transformer")


def _toy(n):
    torch.manual_seed(0)
    tr = torch.from_numpy(_trajs(n))
    feat = torch.randn(n, 16)
    feat[:, :16] = tr[:, -1, :2].repeat(1, 8)  # the target is readable from the feature
    tokens = feat[:, None, :8].repeat(1, 3, 1)
    return tr, feat, tokens


def test_diffusion_head_is_deterministic_and_differentiable():
    tr, feat, tokens = _toy(8)
    head = DiffusionHead(16, 8, width=32)
    head.set_anchors(tr.numpy())
    with torch.no_grad():
        out1, out2 = head(feat, tokens), head(feat, tokens)
    assert out1.shape == (8, 8, 3) and torch.equal(out1, out2)
    loss = head.loss(feat, tokens, tr)
    loss.backward()
    assert torch.isfinite(loss) and head.reg.weight.grad.abs().sum() > 0 and head.cls.weight.grad.abs().sum() > 0


@pytest.mark.slow
def test_diffusion_head_learns():
    torch.manual_seed(0)
    tr = torch.from_numpy(_trajs(48))
    feat = torch.randn(48, 16)
    code = tr[:, -1, :2].repeat(1, 8)  # the target is readable from the feature
    feat[:, :16] = code
    tokens = feat[:, None, :8].repeat(1, 3, 1)
    head = DiffusionHead(16, 8, width=32)
    head.set_anchors(tr.numpy())
    with torch.no_grad():
        out1, out2 = head(feat, tokens), head(feat, tokens)
    assert out1.shape == (48, 8, 3) and torch.equal(out1, out2)
    opt = torch.optim.Adam(head.parameters(), 3e-3)
    first = None
    for _ in range(150):
        loss = head.loss(feat, tokens, tr)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.5 * first
    with torch.no_grad():
        err = (head(feat, tokens) - tr).abs().mean()
    assert err < 0.05


def test_branch_checkpoint_keeps_head_and_anchors(tmp_path):
    model = build_branch("fast", "diffusion")
    model.head.set_anchors(_trajs())
    save_checkpoint(tmp_path / "fast", model, {**model.describe(), "epochs_done": 1})
    loaded = load_branch(tmp_path / "fast", "fast")
    assert loaded.cfg.head == "diffusion" and torch.equal(loaded.head.anchors, model.head.anchors)
    mlp = build_branch("fast", "mlp")
    with pytest.raises(CheckpointMismatch):  # a diffusion checkpoint does not fit an MLP-head branch
        load_checkpoint(tmp_path / "fast", mlp, expected={k: v for k, v in mlp.describe().items() if k != "n_params"})
    with pytest.raises(CheckpointMismatch):
        load_branch(tmp_path / "fast", "slow")
    with pytest.raises(ValueError, match="branch must be one of"):
        build_branch("medium")


@pytest.mark.parametrize("head", ["mlp", "diffusion"])
def test_branch_training_resumes_exactly(tmp_path, monkeypatch, head):
    """2 epochs in one go == killed after epoch 1 and resumed: weights, AdamW moments, schedule, shuffles, noise."""
    import dataclasses

    from asscg.adapters.navsim_like import train_branch as tb

    from .conftest import make_scene

    scenes = [dataclasses.replace(make_scene([{"xy0": (20.0 + 5 * i, 0.0), "v": (3.0, 0.0)}]), scene_id=f"t/{i}/0",
                                  seed=i) for i in range(4)]
    kw = dict(epochs=2, batch_size=2, progress=False, head=head)
    straight = load_branch(tb.train_branch("fast", scenes, tmp_path / "a", **kw), "fast")

    real_save, calls = tb.save_optimizer, []

    def killed_in_epoch_2(stem, opt, meta):  # the first write of epoch 2's checkpoint: nothing of it lands
        calls.append(meta["epochs_done"])
        if meta["epochs_done"] == 2:
            raise KeyboardInterrupt
        return real_save(stem, opt, meta)

    monkeypatch.setattr(tb, "save_optimizer", killed_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        tb.train_branch("fast", scenes, tmp_path / "b", **kw)
    monkeypatch.setattr(tb, "save_optimizer", real_save)
    assert calls == [1, 2] and not (tmp_path / "b" / "fast.json").exists()
    resumed = load_branch(tb.train_branch("fast", scenes, tmp_path / "b", **kw), "fast")
    for (k, a), b in zip(straight.state_dict().items(), resumed.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), k


def test_optimizer_state_refuses_another_model(tmp_path):
    from asscg.core.checkpoint import load_optimizer, save_optimizer

    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(4, 2)
    opt = torch.optim.AdamW(a.parameters())
    a(torch.ones(1, 3)).sum().backward()
    opt.step()
    save_optimizer(tmp_path / "o", opt, {"epochs_done": 1})
    fresh = torch.optim.AdamW(torch.nn.Linear(3, 2).parameters())
    assert load_optimizer(tmp_path / "o", fresh)["epochs_done"] == 1
    assert torch.equal(fresh.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"])
    with pytest.raises(CheckpointMismatch, match="shape"):
        load_optimizer(tmp_path / "o", torch.optim.AdamW(b.parameters()))
    with pytest.raises(CheckpointMismatch, match="optimizer"):
        load_optimizer(tmp_path / "o", torch.optim.SGD(a.parameters(), lr=0.1))
