"""Gate network: step mode equals sequence mode, masking, empty buffer, config validation, determinism, gradients."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from asscg.core.gate import GateConfig, GateNetwork
from asscg.core.gate_io import GateBatch, GateFrame

D, G, C, A = 24, 16, 5, 3



def _batch(b: int = 2, t: int = 30, n: int = 7, seed: int = 0, cue_dim: int = C) -> GateBatch:
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(b, t, n, generator=g) > 0.3
    mask[..., 0] = True
    buffer = torch.randn(b, t, G, generator=g)
    buffer[:, :3] = 0.0  # empty buffer at the start
    return GateBatch(
        tokens=torch.randn(b, t, n, D, generator=g),
        mask=mask,
        buffer=buffer,
        dt=torch.randint(0, 20, (b, t), generator=g).float(),
        cues=torch.randn(b, t, cue_dim, generator=g),
        valid=torch.ones(b, t, dtype=torch.bool),
    )


def _frame(batch: GateBatch, t: int) -> GateFrame:
    return GateFrame(batch.tokens[:, t], batch.mask[:, t], batch.buffer[:, t], batch.dt[:, t], batch.cues[:, t])


def _net(seed: int = 0, perturb: bool = True, cue_dim: int = C, **cfg) -> GateNetwork:
    torch.manual_seed(seed)
    net = GateNetwork(GateConfig(**cfg), token_dim=D, guidance_dim=G, cue_dim=cue_dim, n_actions=A)
    if perturb:  # make the backbone's zero-initialised matrices matter
        with torch.no_grad():
            for p in net.parameters():
                p.add_(0.05 * torch.randn_like(p))
    return net.eval()


CASES = {
    "rwkv7": {},
    "transformer_kv": dict(backbone="transformer"),
    "transformer_recompute": dict(backbone="transformer", backbone_kwargs={"step_mode": "recompute"}),
    "mlp_oneshot": dict(backbone="mlp", n_layers=2, use_buffer=False, use_dt=False),
    "rwkv7_token_match": dict(token_match=True),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_step_equals_forward(case):
    net, batch = _net(**CASES[case]), _batch()
    with torch.no_grad():
        logits, values = net(batch)
        assert logits.shape == (2, 30, A) and values.shape == (2, 30)
        state = net.initial_state(2)
        for t in range(30):
            lt, vt, state = net.step(_frame(batch, t), state)
            torch.testing.assert_close(lt, logits[:, t], atol=1e-5, rtol=0)
            torch.testing.assert_close(vt, values[:, t], atol=1e-5, rtol=0)


def test_masked_tokens_have_no_effect():
    net, batch = _net(), _batch()
    other = dataclasses.replace(batch, tokens=batch.tokens.clone())
    other.tokens[~batch.mask] = 1e4 * torch.randn(int((~batch.mask).sum()), D)
    with torch.no_grad():
        torch.testing.assert_close(net(other), net(batch))
        other.tokens[~batch.mask] = float("nan")
        assert torch.isfinite(net(other)[0]).all()


def test_empty_buffer_gives_finite_outputs_and_zero_cosine():
    net, batch = _net(), _batch()
    batch.buffer.zero_()
    feats = net.features(batch.tokens, batch.mask, batch.buffer, batch.dt, batch.cues)
    assert torch.all(feats[..., D] == 0)  # the cosine column
    logits, values = net(batch)
    assert torch.isfinite(logits).all() and torch.isfinite(values).all()
    logits.sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in net.parameters() if p.grad is not None)


def test_feature_switches_remove_inputs():
    net = _net(backbone="mlp", use_buffer=False, use_dt=False, cue_dim=0)
    assert net.in_proj.in_features == D
    batch = _batch(cue_dim=0)
    other = dataclasses.replace(batch, buffer=torch.randn_like(batch.buffer), dt=batch.dt + 7)
    with torch.no_grad():
        torch.testing.assert_close(net(other), net(batch))
    assert _net().in_proj.in_features == D + 2 + C


def test_gradient_reaches_pooling_and_backbone():
    net, batch = _net(perturb=False), _batch()
    net.train()
    logits, values = net(batch)
    (logits.logsumexp(-1).sum() + values.sum()).backward()
    for module in (net.pool.score, net.pool.norm, net.in_proj, net.backbone.blocks[0].att, net.backbone.blocks[3].ffn):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters()), module


def test_deterministic_for_fixed_seed():
    batch = _batch()
    a, b = _net(seed=3, perturb=False), _net(seed=3, perturb=False)
    with torch.no_grad():
        torch.testing.assert_close(a(batch), b(batch), atol=0, rtol=0)
    assert any(not torch.equal(p, q) for p, q in zip(a.parameters(), _net(seed=4, perturb=False).parameters()))


@pytest.mark.parametrize(
    "field, value",
    [("backbone", "lstm"), ("d_model", 0), ("n_layers", -1), ("head_size", 5), ("pool_hidden", 2.5),
     ("use_buffer", 1), ("use_dt", "yes"), ("dropout", 1.0), ("dt_max", 0.0), ("buffer_proj", "identity"),
     ("token_match", 1)],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"GateConfig.{field}"):
        GateConfig(**{field: value})


def test_unknown_backbone_lists_known_names():
    with pytest.raises(ValueError, match="rwkv7.*transformer|mlp.*rwkv7"):
        GateConfig(backbone="lstm")


def test_describe_and_compatibility():
    net = _net(perturb=False)
    desc = net.describe()
    assert desc["backbone"] == "rwkv7" and desc["n_actions"] == A and desc["token_dim"] == D
    assert desc["n_params"] == sum(p.numel() for p in net.parameters())
    net.check_compatible(desc)
    with pytest.raises(ValueError, match="n_actions"):
        net.check_compatible({**desc, "n_actions": 2})


def test_cue_mlp_encodes_the_leading_cues():
    net = _net(perturb=False, backbone="mlp", n_layers=2, use_buffer=False, use_dt=False, cue_mlp_dim=3,
               cue_mlp_width=256)
    assert net.in_proj.in_features == D + 256 + (C - 3)
    assert net.describe()["cue_mlp_dim"] == 3 and "cue_mlp_dim" not in _net().describe()
    batch = _batch()
    net.train()
    logits, _ = net(batch)
    logits.sum().backward()
    assert net.cue_mlp[0].weight.grad.abs().sum() > 0
    with torch.no_grad():  # the encoded channels change the output
        other = dataclasses.replace(batch, cues=batch.cues.clone().index_fill_(-1, torch.tensor([0]), 5.0))
        assert not torch.allclose(net(other)[0], net(batch)[0])
    with pytest.raises(ValueError, match="cue_mlp_dim"):
        _net(cue_mlp_dim=C + 1)
    with pytest.raises(ValueError, match="GateConfig.cue_mlp_width"):
        GateConfig(cue_mlp_width=0)


def test_learned_buffer_projection_starts_as_the_identity():
    """buffer_proj="learned" with token_dim == guidance_dim: a trainable map that starts where "auto" (identity) is."""
    batch = dataclasses.replace(_batch(), buffer=torch.randn(2, 30, D))
    auto = GateNetwork(GateConfig(), token_dim=D, guidance_dim=D, cue_dim=C, n_actions=A)
    learned = GateNetwork(GateConfig(buffer_proj="learned"), token_dim=D, guidance_dim=D, cue_dim=C, n_actions=A)
    assert not list(auto.buffer_proj.parameters()) and learned.buffer_proj.weight.requires_grad
    learned.load_state_dict(auto.state_dict(), strict=False)  # same weights everywhere else
    args = (batch.tokens, batch.mask, batch.buffer, batch.dt, batch.cues)
    torch.testing.assert_close(learned.features(*args), auto.features(*args))


def test_token_match_finds_the_token_the_buffer_is_about():
    """token_match: the best per-token cosine; 1 when one valid token equals the latent (whatever the pool does),
    masked tokens (even NaN) ignored, 0 for the null vector; gradients stay finite."""
    with pytest.raises(ValueError, match="token_match"):
        GateConfig(token_match=True, use_buffer=False)
    net = GateNetwork(GateConfig(token_match=True), token_dim=G, guidance_dim=G, cue_dim=0, n_actions=A)
    with torch.no_grad():  # an affine-free LayerNorm view: LN(x) is x centred and scaled
        net.pool.norm.weight.fill_(1.0)
        net.pool.norm.bias.zero_()
    g = torch.Generator().manual_seed(1)
    latent = torch.randn(G, generator=g)
    latent -= latent.mean()  # LayerNorm keeps a zero-mean vector's direction
    tokens = torch.randn(3, 5, G, generator=g)
    tokens[:, 2] = 3.0 * latent
    mask = torch.ones(3, 5, dtype=torch.bool)
    tokens[1, 4] = float("nan")
    mask[1, 4] = False
    mask[2, 2] = False  # the matching token is masked in row 2
    buffer = latent.expand(3, G).clone()
    feats = net.features(tokens, mask, buffer, torch.zeros(3), torch.zeros(3, 0))
    match = feats[:, G + 1]
    torch.testing.assert_close(match[:2], torch.ones(2), atol=1e-5, rtol=0)
    assert match[2] < 0.99
    assert torch.all(net.features(tokens, mask, torch.zeros(3, G), torch.zeros(3), torch.zeros(3, 0))[:, G + 1] == 0)
    tokens.requires_grad_(True)
    net.features(tokens, mask, buffer, torch.zeros(3), torch.zeros(3, 0)).sum().backward()
    assert torch.isfinite(tokens.grad[mask]).all()
