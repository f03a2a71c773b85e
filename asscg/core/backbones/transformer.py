"""Causal pre-norm Transformer backbone, parameter-matched to ``rwkv7`` (the paper's ablation alternative).

Positions use rotary embeddings (RoPE) on queries and keys, so there is no maximum context length. Two step
modes compute the same function as sequence mode:

- ``"kv_cache"``: state = per-layer keys and values of all past frames ([B, H, L, N] each); one step costs O(L)
  and the state grows linearly with L;
- ``"recompute"``: state = the backbone inputs of all past frames ([B, L, C]); each step re-runs the whole
  causal forward over the history, O(L^2) -- what a deployment without a cache pays.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from . import Backbone, State, register_backbone

STEP_MODES = ("kv_cache", "recompute")


def _rope(x: torch.Tensor, pos: torch.Tensor, inv_freq: torch.Tensor) -> torch.Tensor:
    """Rotate-half RoPE. x: [B, H, T, N]; pos: [T] float positions [frames]."""
    ang = pos[:, None] * inv_freq[None, :]  # [T, N/2]
    cos, sin = ang.cos(), ang.sin()
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([x1 * cos - x2 * sin, x2 * cos + x1 * sin], dim=-1)


class _Layer(nn.Module):
    def __init__(self, d_model: int, n_head: int, ffn_hidden: int, n_layers: int):
        super().__init__()
        self.n_head = n_head
        self.ln1, self.ln2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.qkv = nn.Linear(d_model, 3 * d_model, bias=False)
        self.out = nn.Linear(d_model, d_model, bias=False)
        self.fc1 = nn.Linear(d_model, ffn_hidden)
        self.fc2 = nn.Linear(ffn_hidden, d_model)
        if not self.qkv.weight.is_meta:
            with torch.no_grad():
                for lin in (self.qkv, self.out, self.fc1, self.fc2):
                    nn.init.normal_(lin.weight, std=0.02)
                    if lin.bias is not None:
                        lin.bias.zero_()
                # GPT-2 style: residual branches scaled down with depth.
                self.out.weight.mul_(1 / math.sqrt(2 * n_layers))
                self.fc2.weight.mul_(1 / math.sqrt(2 * n_layers))

    def qkv_heads(self, x: torch.Tensor, pos: torch.Tensor, inv_freq: torch.Tensor):
        b, t, c = x.shape
        q, k, v = self.qkv(self.ln1(x)).view(b, t, 3, self.n_head, c // self.n_head).permute(2, 0, 3, 1, 4)
        return _rope(q, pos, inv_freq), _rope(k, pos, inv_freq), v

    def finish(self, x: torch.Tensor, att: torch.Tensor) -> torch.Tensor:
        b, _, t, _ = att.shape
        x = x + self.out(att.transpose(1, 2).reshape(b, t, -1))
        return x + self.fc2(F.gelu(self.fc1(self.ln2(x))))


def matched_ffn_hidden(d_model: int, n_layers: int, head_size: int) -> int:
    """FFN width that makes the Transformer's parameter count closest to ``rwkv7`` at the same sizes."""
    from .rwkv7 import RWKV7

    with torch.device("meta"):  # count without initialising (and without touching the global RNG)
        target = sum(p.numel() for p in RWKV7(d_model, n_layers, head_size).parameters())
    c = d_model
    fixed = n_layers * (4 * c + 4 * c * c + c) + 2 * c  # 2 LayerNorms, qkv+out, fc2 bias per layer; final LN
    return max(8, round((target - fixed) / (n_layers * (2 * c + 1))))


@register_backbone("transformer")
class Transformer(Backbone):
    """Causal pre-norm Transformer (RoPE, GELU FFN, final LayerNorm).

    Args:
        d_model: width C [channels]; a multiple of ``head_size``.
        n_layers: number of blocks.
        head_size: channels per attention head (even, for RoPE).
        ffn_hidden: FFN width; ``None`` matches the parameter count of ``rwkv7`` at the same sizes.
        step_mode: ``"kv_cache"`` or ``"recompute"`` (see the module docstring); may be changed after construction
            (it only affects ``initial_state`` and ``step``).
        rope_base: RoPE frequency base.
    """

    def __init__(
        self,
        d_model: int = 64,
        n_layers: int = 4,
        head_size: int = 16,
        ffn_hidden: int | None = None,
        step_mode: str = "kv_cache",
        rope_base: float = 10000.0,
    ):
        super().__init__()
        if d_model <= 0 or head_size <= 0 or d_model % head_size or head_size % 2:
            raise ValueError(f"transformer: d_model ({d_model}) must be a multiple of an even head_size ({head_size})")
        if n_layers < 1:
            raise ValueError(f"transformer: n_layers must be >= 1, got {n_layers}")
        if step_mode not in STEP_MODES:
            raise ValueError(f"transformer: step_mode must be one of {STEP_MODES}, got {step_mode!r}")
        self.d_model, self.n_layers, self.head_size = d_model, n_layers, head_size
        self.n_head = d_model // head_size
        self.ffn_hidden = ffn_hidden if ffn_hidden is not None else matched_ffn_hidden(d_model, n_layers, head_size)
        self.step_mode = step_mode
        self.layers = nn.ModuleList(_Layer(d_model, self.n_head, self.ffn_hidden, n_layers) for _ in range(n_layers))
        self.ln_out = nn.LayerNorm(d_model)
        inv_freq = 1.0 / rope_base ** (torch.arange(0, head_size, 2, dtype=torch.float32) / head_size)
        self.register_buffer("inv_freq", inv_freq, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Sequence mode: [B,T,C] -> [B,T,C], causal."""
        pos = torch.arange(x.shape[1], device=x.device, dtype=torch.float32)
        for layer in self.layers:
            q, k, v = layer.qkv_heads(x, pos, self.inv_freq)
            x = layer.finish(x, F.scaled_dot_product_attention(q, k, v, is_causal=True))
        return self.ln_out(x)

    def initial_state(self, batch_size: int) -> State:
        p = self._param()
        if self.step_mode == "recompute":
            return (p.new_zeros(batch_size, 0, self.d_model),)
        empty = p.new_zeros(batch_size, self.n_head, 0, self.head_size)
        return tuple(empty for _ in range(2 * self.n_layers))

    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One frame: x [B,C] -> (y [B,C], new state). The state grows by one frame (see ``step_mode``)."""
        if self.step_mode == "recompute":
            hist = torch.cat([state[0], x.unsqueeze(1)], 1)
            return self.step_recompute(hist), (hist,)
        x = x.unsqueeze(1)
        pos = torch.full((1,), float(state[0].shape[2]), device=x.device)
        new_state: list[torch.Tensor] = []
        for i, layer in enumerate(self.layers):
            q, k, v = layer.qkv_heads(x, pos, self.inv_freq)
            k, v = torch.cat([state[2 * i], k], 2), torch.cat([state[2 * i + 1], v], 2)
            x = layer.finish(x, F.scaled_dot_product_attention(q, k, v))  # the last frame sees every frame
            new_state += [k, v]
        return self.ln_out(x).squeeze(1), tuple(new_state)

    def step_recompute(self, x_hist: torch.Tensor) -> torch.Tensor:
        """Full recompute: the output at the last frame of ``x_hist`` [B,L,C] -> [B,C]."""
        return self.forward(x_hist)[:, -1]
