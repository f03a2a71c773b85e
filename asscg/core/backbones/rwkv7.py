"""RWKV-7 "x070" ("Goose") in plain PyTorch, following BlinkDL's RWKV-LM ``RWKV-v7`` (see
``reference/rwkv7_timm_grpo.md`` section 1 for the equations, the initialisation and the recurrent state).

Per block: ``x = x + TMix(ln1(x), v_first); x = x + CMix(ln2(x))``, with ``ln0`` before block 0 and a final
``ln_out``. The time mix is the generalised delta rule on a per-head state ``S`` of shape [N, N] (rows: value
dim, columns: key dim)::

    S_t = S_{t-1} diag(w_t) + (S_{t-1} a_t) b_t^T + v_t k_t^T,    a = -kk, b = kk * a,    y_t = S_t r_t

State per layer: ``(att_x_prev [B,C], S [B,H,N,N] float32, ffn_x_prev [B,C])`` -- constant in the frame index.

Two step paths that compute the same function (checked to 1e-5 by the tests):

- the *reference* step runs the sequence code on one frame (used whenever autograd is on);
- the *fused* step (used under ``torch.no_grad`` / ``torch.inference_mode``) folds the six token-shift lerps into
  the projection weights so that all first-stage projections of a layer are one matmul of ``[x, x_prev]``, the
  second LoRA stages are one block-diagonal matmul and the WKV update is one bmm plus two broadcast ``addcmul``
  (optionally run through TorchScript, ``script_step``). At batch 1 and C = 64 a step is bound by per-op and interpreter
  overhead, not FLOPs, so fewer ops is what makes it fast (``bench/gate_latency.py`` measures both paths). The
  fused weights are cached and rebuilt when a parameter changes.
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import nn

from . import Backbone, State, register_backbone

_W_SCALE = math.exp(-0.5)  # 0.606531...: w = exp(-e^-0.5 * sigmoid(d)) lies in (0.545, 1)


def _lora_rank(c: int, factor: float) -> int:
    # Reference ranks are max(32, round(f*sqrt(C)/32)*32), sized for C >= 512; at gate widths we keep the same
    # sqrt(C) scaling with a granularity (and floor) of 8.
    return max(8, round(factor * math.sqrt(c) / 8) * 8)


def _ortho_(x: torch.Tensor, scale: float) -> None:
    gain = math.sqrt(x.shape[0] / x.shape[1]) if x.shape[0] > x.shape[1] else 1.0
    nn.init.orthogonal_(x, gain=gain * scale)


class TimeMix(nn.Module):
    """RWKV-7 time mixing of one layer (BlinkDL parameter names)."""

    def __init__(self, d_model: int, head_size: int, layer_id: int, n_layers: int):
        super().__init__()
        c, n = d_model, head_size
        self.layer_id, self.n_head, self.head_size = layer_id, c // n, n
        d_w, d_a, d_v, d_g = _lora_rank(c, 2.5), _lora_rank(c, 2.5), _lora_rank(c, 1.7), _lora_rank(c, 5.0)
        e = torch.empty
        self.x_r, self.x_w, self.x_k = nn.Parameter(e(c)), nn.Parameter(e(c)), nn.Parameter(e(c))
        self.x_v, self.x_a, self.x_g = nn.Parameter(e(c)), nn.Parameter(e(c)), nn.Parameter(e(c))
        self.w0, self.w1, self.w2 = nn.Parameter(e(c)), nn.Parameter(e(c, d_w)), nn.Parameter(e(d_w, c))
        self.a0, self.a1, self.a2 = nn.Parameter(e(c)), nn.Parameter(e(c, d_a)), nn.Parameter(e(d_a, c))
        if layer_id > 0:  # layer 0 defines v_first and has no value-residual LoRA
            self.v0, self.v1, self.v2 = nn.Parameter(e(c)), nn.Parameter(e(c, d_v)), nn.Parameter(e(d_v, c))
        self.g1, self.g2 = nn.Parameter(e(c, d_g)), nn.Parameter(e(d_g, c))
        self.k_k, self.k_a, self.r_k = nn.Parameter(e(c)), nn.Parameter(e(c)), nn.Parameter(e(self.n_head, n))
        self.receptance = nn.Linear(c, c, bias=False)
        self.key = nn.Linear(c, c, bias=False)
        self.value = nn.Linear(c, c, bias=False)
        self.output = nn.Linear(c, c, bias=False)
        self.ln_x = nn.GroupNorm(self.n_head, c, eps=n * 1e-5)  # 64e-5 at N = 64: the reference's eps
        if not self.w0.is_meta:
            self._init(layer_id, n_layers)

    @torch.no_grad()
    def _init(self, l: int, n_layers: int) -> None:
        c, n = self.w0.numel(), self.head_size
        r01 = l / (n_layers - 1) if n_layers > 1 else 0.0
        r10 = 1.0 - l / n_layers
        idx = torch.arange(c, dtype=torch.float64)
        ddd = idx / c
        for name, p in (("x_r", 0.2), ("x_w", 0.9), ("x_k", 0.7), ("x_v", 0.7), ("x_a", 0.9), ("x_g", 0.2)):
            getattr(self, name).copy_(1.0 - ddd.pow(p * r10))
        linear = idx / (c - 1) - 0.5
        z = ((idx % n) - (n - 1) / 2) / ((n - 1) / 2)
        zigzag = z * z.abs()
        www = -6 + 6 * (idx / (c - 1)).pow(1 + r01**0.3)
        self.w0.copy_(www + 0.5 + 2.5 * zigzag)
        self.a0.copy_(-0.19 + 0.3 * zigzag + 0.4 * linear)
        self.k_k.copy_(0.71 - 0.1 * linear)
        self.k_a.fill_(1.02)
        self.r_k.fill_(-0.04)
        pairs = [(self.w1, self.w2), (self.a1, self.a2), (self.g1, self.g2)]
        if l > 0:
            self.v0.copy_(0.73 - 0.4 * linear)
            pairs.append((self.v1, self.v2))
        for first, second in pairs:
            first.zero_()
            _ortho_(second, 0.1)
        bound = c**-0.5
        nn.init.uniform_(self.receptance.weight, -0.5 * bound, 0.5 * bound)
        nn.init.uniform_(self.key.weight, -0.05 * bound, 0.05 * bound)
        nn.init.uniform_(self.value.weight, -0.5 * bound, 0.5 * bound)
        self.output.weight.zero_()
        self.ln_x.weight.fill_(((l + 1) / n_layers) ** 0.7)
        self.ln_x.bias.zero_()

    def forward(
        self, x: torch.Tensor, x_prev: torch.Tensor, s: torch.Tensor, v_first: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """x: [B,T,C] ln1 output; x_prev: [B,C]; s: [B,H,N,N]. Returns (out, new x_prev, new s, v_first)."""
        b, t, c = x.shape
        h, n = self.n_head, self.head_size
        xx = torch.cat([x_prev.unsqueeze(1), x[:, :-1]], 1) - x
        xr, xw, xk = x + xx * self.x_r, x + xx * self.x_w, x + xx * self.x_k
        xv, xa, xg = x + xx * self.x_v, x + xx * self.x_a, x + xx * self.x_g
        r, k, v = self.receptance(xr), self.key(xk), self.value(xv)
        w = torch.exp(-_W_SCALE * torch.sigmoid(self.w0 + torch.tanh(xw @ self.w1) @ self.w2))
        a = torch.sigmoid(self.a0 + (xa @ self.a1) @ self.a2)
        if self.layer_id == 0:
            v_first = v
        else:
            v = v + (v_first - v) * torch.sigmoid(self.v0 + (xv @ self.v1) @ self.v2)
        g = torch.sigmoid(xg @ self.g1) @ self.g2
        kk = F.normalize((k * self.k_k).view(b, t, h, n), dim=-1, p=2.0)
        k = k * (1 + (a - 1) * self.k_a)
        heads = lambda z: z.view(b, t, h, n)  # noqa: E731
        y, s = _wkv(heads(r), heads(w), heads(k), heads(v), -kk, kk * heads(a), s)
        y = self.ln_x(y.reshape(b * t, c)).view(b, t, c)
        y = y + ((r * k).view(b, t, h, n) * self.r_k).sum(-1, keepdim=True).mul(heads(v)).view(b, t, c)
        return self.output(y * g), x[:, -1], s, v_first


def _wkv(r, w, k, v, a, b, s):
    """The x070 recurrence over T (inputs [B,T,H,N], state [B,H,N,N] float32); returns (y [B,T,H,N], s)."""
    dtype = r.dtype
    r, w, k, v, a, b = (z.float() for z in (r, w, k, v, a, b))
    ys = []
    for t in range(r.shape[1]):
        # (S a) uses the state before the decay, as in the CUDA kernel.
        sa = s @ a[:, t, :, :, None]
        s = s * w[:, t, :, None, :] + sa @ b[:, t, :, None, :] + v[:, t, :, :, None] @ k[:, t, :, None, :]
        ys.append(s @ r[:, t, :, :, None])
    return torch.stack(ys, 1).squeeze(-1).to(dtype), s


class ChannelMix(nn.Module):
    """RWKV-7 channel mixing: token-shift lerp, then ``value(relu(key(x))^2)`` (hidden 4C, no receptance)."""

    def __init__(self, d_model: int, layer_id: int, n_layers: int):
        super().__init__()
        self.x_k = nn.Parameter(torch.empty(d_model))
        self.key = nn.Linear(d_model, 4 * d_model, bias=False)
        self.value = nn.Linear(4 * d_model, d_model, bias=False)
        if not self.x_k.is_meta:
            with torch.no_grad():
                ddd = torch.arange(d_model, dtype=torch.float64) / d_model
                self.x_k.copy_(1.0 - ddd.pow((1.0 - layer_id / n_layers) ** 4))
                bound = 0.5 * d_model**-0.5
                nn.init.uniform_(self.key.weight, -bound, bound)
                self.value.weight.zero_()

    def forward(self, x: torch.Tensor, x_prev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        xx = torch.cat([x_prev.unsqueeze(1), x[:, :-1]], 1) - x
        return self.value(torch.relu(self.key(x + xx * self.x_k)) ** 2), x[:, -1]


class Block(nn.Module):
    def __init__(self, d_model: int, head_size: int, layer_id: int, n_layers: int):
        super().__init__()
        self.layer_id = layer_id
        if layer_id == 0:
            self.ln0 = nn.LayerNorm(d_model)
        self.ln1, self.ln2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.att = TimeMix(d_model, head_size, layer_id, n_layers)
        self.ffn = ChannelMix(d_model, layer_id, n_layers)


@register_backbone("rwkv7")
class RWKV7(Backbone):
    """RWKV-7 x070 stack.

    Args:
        d_model: C, the width [channels]; a multiple of ``head_size``.
        n_layers: number of blocks.
        head_size: N, channels per head (H = C / N heads).
        fused_step: use the fused inference step when autograd is off (``False`` forces the reference step).
        script_step: run the fused step through TorchScript: about 0.1 ms less per step at batch 1 on CPU once
            warm, but the first calls pay ~0.1 s of profiling/optimisation and TorchScript is deprecated, so it is
            opt-in; falls back to eager if scripting fails.
    """

    def __init__(
        self,
        d_model: int = 64,
        n_layers: int = 4,
        head_size: int = 16,
        fused_step: bool = True,
        script_step: bool = False,
    ):
        super().__init__()
        if d_model <= 0 or head_size < 2 or d_model % head_size:
            raise ValueError(f"rwkv7: d_model ({d_model}) must be a positive multiple of head_size ({head_size} >= 2)")
        if n_layers < 1:
            raise ValueError(f"rwkv7: n_layers must be >= 1, got {n_layers}")
        self.d_model, self.n_layers, self.head_size = d_model, n_layers, head_size
        self.n_head = d_model // head_size
        self.fused_step, self.script_step = fused_step, script_step
        self.blocks = nn.ModuleList(Block(d_model, head_size, i, n_layers) for i in range(n_layers))
        self.ln_out = nn.LayerNorm(d_model)
        self._fused: list | None = None
        self._fused_key: tuple | None = None
        self._fused_params: list[nn.Parameter] = []

    def initial_state(self, batch_size: int) -> State:
        p = self._param()
        state = []
        for _ in range(self.n_layers):
            state.append(p.new_zeros(batch_size, self.d_model))
            state.append(torch.zeros(batch_size, self.n_head, self.head_size, self.head_size, device=p.device))
            state.append(p.new_zeros(batch_size, self.d_model))
        return tuple(state)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Sequence mode from the zero state: [B,T,C] -> [B,T,C]."""
        return self.forward_with_state(x, self.initial_state(x.shape[0]))[0]

    def forward_with_state(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """Sequence mode from ``state``: [B,T,C] -> ([B,T,C], state after the last frame)."""
        new_state: list[torch.Tensor] = []
        v_first = None
        for i, blk in enumerate(self.blocks):
            if i == 0:
                x = blk.ln0(x)
            att_prev, s, ffn_prev = state[3 * i : 3 * i + 3]
            y, att_prev, s, v_first = blk.att(blk.ln1(x), att_prev, s, v_first)
            x = x + y
            y, ffn_prev = blk.ffn(blk.ln2(x), ffn_prev)
            x = x + y
            new_state += [att_prev, s, ffn_prev]
        return self.ln_out(x), tuple(new_state)

    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """One frame: x [B,C] -> (y [B,C], new state). O(1) time and memory in the frame index."""
        if self.fused_step and not torch.is_grad_enabled():
            return self._step_fused(x, state)
        y, state = self.forward_with_state(x.unsqueeze(1), state)
        return y.squeeze(1), state

    # ---- fused inference step ---------------------------------------------------------------------------------

    def invalidate_fused(self) -> None:
        """Drop the cached fused weights (needed only after editing parameters through ``.data``)."""
        self._fused, self._fused_key = None, None

    def _fused_weights(self) -> list:
        # Rebuilt whenever a parameter changes: in-place updates (optimiser steps, load_state_dict) bump the
        # tensors' version counters, and moving the module changes the storage.
        if self._fused is None:
            self._fused_params = list(self.parameters())
        params = self._fused_params
        try:
            key = (params[0].data_ptr(), *[p._version for p in params])
        except RuntimeError:  # parameters created under inference_mode have no version counter
            key = tuple(p.data_ptr() for p in params)
        if self._fused is None or key != self._fused_key:
            with torch.no_grad():
                self._fused = [self._fuse_block(blk) for blk in self.blocks]
            self._fused_key = key
        return self._fused

    def _fuse_block(self, blk: Block) -> list[torch.Tensor]:
        att, ffn, c = blk.att, blk.ffn, self.d_model

        # x_o = x + (x_prev - x) * mu_o  =>  M x_o = M diag(1 - mu_o) x + M diag(mu_o) x_prev, so every first-stage
        # projection of the layer is one matmul of [x, x_prev] with a [2C, D] weight.
        def both(m: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:  # m: [C_in, D_out] (x @ m)
            return torch.cat([(1 - mu)[:, None] * m, mu[:, None] * m], 0)

        wt = lambda lin: lin.weight.t()  # noqa: E731
        cols = [
            both(wt(att.receptance), att.x_r),
            both(wt(att.receptance) * att.r_k.reshape(1, c), att.x_r),  # r * r_k for the bonus term
            both(wt(att.key), att.x_k),
            both(wt(att.key) * att.k_k[None, :], att.x_k),  # k * k_k for the removal key kk
            both(wt(att.value), att.x_v),
            both(att.w1, att.x_w),
            both(att.a1, att.x_a),
        ]
        seconds, biases = [att.w2, att.a2], [att.w0, att.a0]
        if blk.layer_id > 0:
            cols.append(both(att.v1, att.x_v))
            seconds.append(att.v2)
            biases.append(att.v0)
        cols.append(both(att.g1, att.x_g))
        seconds.append(att.g2)
        biases.append(torch.zeros_like(att.w0))
        ln0 = (blk.ln0.weight, blk.ln0.bias) if blk.layer_id == 0 else (att.w0.new_empty(0), att.w0.new_empty(0))
        fused = [
            *ln0, blk.ln1.weight, blk.ln1.bias, blk.ln2.weight, blk.ln2.bias,
            torch.cat(cols, 1),  # w_first [2C, 5C + ranks]
            torch.block_diag(*seconds),  # w_second [sum ranks, n_out * C]
            torch.cat(biases),  # b_second
            1 - att.k_a, att.k_a, att.ln_x.weight, att.ln_x.bias,
            att.output.weight.t(), both(wt(ffn.key), ffn.x_k), ffn.value.weight.t(),
        ]
        return [t.detach().contiguous() for t in fused]

    def _step_fused(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        step = _scripted_fused_step() if self.script_step else _fused_step
        y, new_state = step(
            x, list(state), self._fused_weights(), self.ln_out.weight, self.ln_out.bias, self.n_head, self.head_size,
            self.blocks[0].att.w1.shape[1], self.blocks[0].att.g1.shape[1], self.blocks[0].att.ln_x.eps,
        )
        return y, tuple(new_state)


def _fused_step(
    x: torch.Tensor,
    state: list[torch.Tensor],
    layers: list[list[torch.Tensor]],
    ln_out_w: torch.Tensor,
    ln_out_b: torch.Tensor,
    h: int,
    n: int,
    d_w: int,
    d_g: int,
    gn_eps: float,
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The fused inference step over all layers (weights from ``RWKV7._fuse_block``); same maths as ``TimeMix``."""
    bsz, c = x.shape[0], x.shape[1]
    bh = bsz * h
    eps = 1e-5  # nn.LayerNorm default, as in every RWKV LayerNorm
    new_state: list[torch.Tensor] = []
    v_first = x  # placeholder; layer 0 sets it
    for i, f in enumerate(layers):
        ln0_w, ln0_b, ln1_w, ln1_b, ln2_w, ln2_b, w_first, w_second, b_second = f[:9]
        one_minus_ka, k_a, lnx_w, lnx_b, w_out, w_ffn_key, w_ffn_value = f[9:]
        if i == 0:
            x = F.layer_norm(x, [c], ln0_w, ln0_b, eps)
        att_prev, s, ffn_prev = state[3 * i], state[3 * i + 1], state[3 * i + 2]
        xa = F.layer_norm(x, [c], ln1_w, ln1_b, eps)
        z = torch.mm(torch.cat([xa, att_prev], 1), w_first)
        r, rr, k, kk, v = z[:, :c], z[:, c : 2 * c], z[:, 2 * c : 3 * c], z[:, 3 * c : 4 * c], z[:, 4 * c : 5 * c]
        # Second LoRA stages in one block-diagonal matmul over [tanh(w-lora), a-lora, (v-lora), sigmoid(g-lora)].
        lora = z[:, 5 * c :]
        m = lora.shape[1]
        hidden = torch.cat([torch.tanh(lora[:, :d_w]), lora[:, d_w : m - d_g], torch.sigmoid(lora[:, m - d_g :])], 1)
        n_out = w_second.shape[1] // c  # 3 (w, a, g) at layer 0, else 4 (w, a, v, g)
        d = torch.addmm(b_second, hidden, w_second)
        sig = torch.sigmoid(d[:, : (n_out - 1) * c])
        w = torch.exp(sig[:, :c] * -0.6065306597126334)  # -e^-0.5, as _W_SCALE (a literal for TorchScript)
        a = sig[:, c : 2 * c]
        g = d[:, (n_out - 1) * c :]
        if i == 0:
            v_first = v
        else:
            v = torch.lerp(v, v_first, sig[:, 2 * c :])
        kk = F.normalize(kk.reshape(bsz, h, n), p=2.0, dim=-1).reshape(bh, n, 1)
        kb = (k * torch.addcmul(one_minus_ka, a, k_a)).reshape(bh, 1, n)  # k * (1 + (a - 1) * k_a)
        vb = v.reshape(bh, n, 1)
        sb = s.reshape(bh, n, n)
        # S' = S diag(w) + (S a) b^T + v k^T with a = -kk (sign folded into value=-1); the rank-1 terms as broadcast
        # products, which are cheaper than (b)addbmm at these sizes.
        sa = torch.bmm(sb, kk)
        sb = torch.addcmul(sb * w.reshape(bh, 1, n), sa, kk.reshape(bh, 1, n) * a.reshape(bh, 1, n), value=-1.0)
        sb = torch.addcmul(sb, vb, kb)
        y = F.group_norm(torch.bmm(sb, r.reshape(bh, n, 1)).reshape(bsz, c), h, lnx_w, lnx_b, gn_eps)
        bonus = torch.bmm(rr.reshape(bh, 1, n), kb.transpose(1, 2))  # sum_n r * r_k * k, per head
        y = torch.addcmul(y.reshape(bh, n), bonus.reshape(bh, 1), vb.reshape(bh, n)).reshape(bsz, c)
        x = torch.addmm(x, y * g, w_out)
        xf = F.layer_norm(x, [c], ln2_w, ln2_b, eps)
        hid = torch.relu(torch.mm(torch.cat([xf, ffn_prev], 1), w_ffn_key))
        x = torch.addmm(x, hid * hid, w_ffn_value)
        new_state += [xa, sb.reshape(bsz, h, n, n), xf]
    return F.layer_norm(x, [c], ln_out_w, ln_out_b, eps), new_state


_SCRIPTED: list = []


def _scripted_fused_step():
    if not _SCRIPTED:
        try:
            with warnings.catch_warnings():  # torch >= 2.10 flags TorchScript as deprecated; it still helps here
                warnings.simplefilter("ignore", DeprecationWarning)
                _SCRIPTED.append(torch.jit.script(_fused_step))
        except Exception:  # TorchScript unavailable or unsupported here: the eager function computes the same
            _SCRIPTED.append(_fused_step)
    return _SCRIPTED[0]
