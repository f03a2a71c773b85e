"""Backbones: step mode reproduces sequence mode, state sizes, causality, parameter matching, registry."""

from __future__ import annotations

import pytest
import torch

from asscg.core.backbones import BACKBONES, Backbone, build_backbone, register_backbone
from asscg.core.backbones.transformer import Transformer

SIZES = dict(d_model=64, n_layers=4, head_size=16)



def _perturbed(name: str, seed: int = 0, **kwargs) -> Backbone:
    """A backbone whose zero-initialised matrices (RWKV output/FFN value, LoRA first stages) are made non-zero, so
    that every path contributes to the output and a step/sequence mismatch anywhere would show."""
    torch.manual_seed(seed)
    m = build_backbone(name, **{**SIZES, **kwargs})
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return m.eval()


def _run_steps(m: Backbone, x: torch.Tensor) -> tuple[torch.Tensor, list[int]]:
    state, ys, sizes = m.initial_state(x.shape[0]), [], []
    for t in range(x.shape[1]):
        y, state = m.step(x[:, t], state)
        ys.append(y)
        sizes.append(m.state_nbytes(state))
    return torch.stack(ys, 1), sizes


@pytest.mark.parametrize(
    "grad, script", [(True, True), (False, False), (False, True)], ids=["reference", "fused_eager", "fused_script"]
)
def test_rwkv7_step_matches_sequence_over_200_frames(grad, script):
    m = _perturbed("rwkv7", script_step=script)
    x = torch.randn(2, 200, 64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y_seq = m(x)
    with torch.set_grad_enabled(grad):
        y_step, sizes = _run_steps(m, x)
    torch.testing.assert_close(y_step.detach(), y_seq, atol=1e-5, rtol=0)
    assert len(set(sizes)) == 1  # O(1) memory in the frame index
    expected = 4 * (2 * 2 * 64 * 4 + 2 * 4 * 16 * 16 * 4)  # layers x (2 shift vectors + S) x bytes
    assert sizes[0] == expected


def test_rwkv7_fused_step_follows_parameter_updates():
    m = _perturbed("rwkv7")
    x = torch.randn(1, 5, 64, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        _run_steps(m, x)  # builds the fused weights
        m.blocks[1].att.x_k.add_(0.3)  # in-place update (as an optimiser does)
        m.blocks[2].ffn.value.weight.mul_(2.0)
        y_step, _ = _run_steps(m, x)
        torch.testing.assert_close(y_step, m(x), atol=1e-5, rtol=0)


def test_rwkv7_init_follows_reference():
    m = build_backbone("rwkv7", **SIZES)
    att0, att3 = m.blocks[0].att, m.blocks[3].att
    assert not hasattr(att0, "v0") and hasattr(att3, "v0")  # layer 0 has no value-residual LoRA
    assert att0.ln_x.eps == pytest.approx(16e-5)
    assert torch.all(att0.output.weight == 0) and torch.all(m.blocks[0].ffn.value.weight == 0)
    assert torch.all(att0.w1 == 0) and att0.w1.shape[1] >= 8
    w = torch.exp(-0.606531 * torch.sigmoid(att0.w0))
    assert torch.all((w > 0.545) & (w < 1))


def test_transformer_kv_cache_equals_recompute_equals_sequence():
    m = _perturbed("transformer")
    x = torch.randn(2, 40, 64, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        y_seq = m(x)
        m.step_mode = "kv_cache"
        y_kv, kv_sizes = _run_steps(m, x)
        m.step_mode = "recompute"
        y_re, _ = _run_steps(m, x)
        torch.testing.assert_close(y_kv, y_seq, atol=1e-5, rtol=0)
        torch.testing.assert_close(y_re, y_seq, atol=1e-5, rtol=0)
        torch.testing.assert_close(m.step_recompute(x[:, :17]), y_seq[:, 16], atol=1e-5, rtol=0)
    per_frame = kv_sizes[1] - kv_sizes[0]
    assert per_frame == 2 * 4 * 2 * 64 * 4 and kv_sizes[-1] == 40 * per_frame  # grows linearly with L


def test_transformer_handles_long_context():
    m = build_backbone("transformer", **SIZES).eval()
    with torch.no_grad():
        y = m(torch.randn(1, 2048, 64))
    assert torch.isfinite(y).all()


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_backbone_contract(name):
    m = _perturbed(name)
    x = torch.randn(2, 12, 64, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        y = m(x)
        assert y.shape == x.shape
        y_step, _ = _run_steps(m, x)
        torch.testing.assert_close(y_step, y, atol=1e-5, rtol=0)
        x2 = x.clone()
        x2[:, 7:] += 1.0
        torch.testing.assert_close(m(x2)[:, :7], y[:, :7], atol=1e-6, rtol=0)  # causal


def test_mlp_has_no_state_and_no_context():
    m = _perturbed("mlp")
    assert m.initial_state(3) == () and m.state_nbytes(()) == 0
    x = torch.randn(1, 6, 64)
    with torch.no_grad():
        torch.testing.assert_close(m(x)[:, 3], m(x[:, 3:4])[:, 0])


def test_parameter_counts_matched():
    n = {name: sum(p.numel() for p in build_backbone(name, **SIZES).parameters()) for name in ("rwkv7", "transformer")}
    assert abs(n["transformer"] - n["rwkv7"]) / n["rwkv7"] < 0.10, n
    for sizes in (dict(d_model=32, n_layers=2, head_size=8), dict(d_model=128, n_layers=6, head_size=32)):
        a = sum(p.numel() for p in build_backbone("rwkv7", **sizes).parameters())
        b = sum(p.numel() for p in build_backbone("transformer", **sizes).parameters())
        assert abs(a - b) / a < 0.05, (sizes, a, b)


def test_registry_errors():
    with pytest.raises(KeyError, match="rwkv7"):
        build_backbone("lstm", **SIZES)
    with pytest.raises(KeyError, match="already registered"):
        register_backbone("rwkv7")(Transformer)
    with pytest.raises(ValueError, match="step_mode"):
        build_backbone("transformer", **SIZES, step_mode="bogus")
    with pytest.raises(ValueError, match="head_size"):
        build_backbone("rwkv7", d_model=64, n_layers=2, head_size=24)
