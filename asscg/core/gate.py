"""The ASSCG gate network (paper section 4.4).

Per frame t the gate reads the scene tokens x_t, the buffer latent b_ref, the frames since the last query dt and
optional adapter cues, and builds the feature ``[Pool(x_t), cos(Proj(Pool(x_t)), b_ref), log-dt, cues]``:

- ``Pool``: attention pooling over the valid tokens -- LayerNorm, then a Linear-GELU-Linear score per token, a
  masked softmax over tokens, and the softmax-weighted sum of the *normalised* tokens. The pooled feature keeps
  the token width (token_dim); the input projection below maps the whole feature to d_model.
- ``cos``: cosine similarity between the pooled feature, mapped to guidance_dim by a learned bias-free ``Proj``
  (identity when token_dim == guidance_dim), and b_ref. It is 0 for the null vector (empty buffer or DROP).
- log-dt: ``log1p(dt) / log1p(dt_max)``, about 1 at the longest reuse.

The feature goes through a Linear to d_model, a temporal backbone (``asscg.core.backbones``), and two linear
heads: policy logits over the action space and a scalar value (PPO). Sequence mode (``forward``, training) and
step mode (``step``, online, with the backbone's cached state) compute the same function.

The one-shot binary gate uses ``GateConfig(backbone="mlp", use_buffer=False, use_dt=False)`` with a cue vector.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

import torch
from torch import nn

from .backbones import BACKBONES, Backbone, State, build_backbone
from .gate_io import GateBatch, GateFrame


@dataclass
class GateConfig:
    """Gate network hyper-parameters.

    Attributes:
        backbone: registered backbone name (``asscg.core.backbones.BACKBONES``).
        d_model: backbone width [channels].
        n_layers: backbone depth.
        head_size: channels per head (rwkv7, transformer); must divide d_model.
        pool_hidden: hidden width of the attention-pooling score MLP.
        use_buffer: include the cosine(pooled tokens, buffer latent) feature.
        use_dt: include the log-scaled frames-since-query feature.
        dropout: dropout on the projected input feature, in [0, 1).
        dt_max: the dt [frames] that maps to 1 after log scaling (the episode length is a good choice).
        backbone_kwargs: extra keyword arguments for the backbone (e.g. ``{"step_mode": "recompute"}``).
        cue_mlp_dim: encode the first ``cue_mlp_dim`` cue channels (e.g. a flattened trajectory) with a learned
            2-layer MLP to ``cue_mlp_width`` channels before the projection (0 = cues enter raw).
        cue_mlp_width: output width of that MLP.
        token_match: add a second buffer feature, the best cosine over the valid tokens: ``max_i cos(Proj(LN(x_i)),
            b_ref)`` (0 for the null vector). The pooled cosine compares the buffer with a mix of all tokens (the
            pool also has to carry what the policy needs from the other tokens); this one finds the token the
            guidance is about, so a stale or wrong latent shows even when the pool looks elsewhere. Needs use_buffer.
        buffer_proj: the map of the pooled feature to guidance_dim before the cosine: "auto" (identity when
            token_dim == guidance_dim, else learned) or "learned" (always a learned bias-free Linear, initialised
            to the identity where the sizes match, so it can learn to ignore pooled channels that carry other
            tokens than the one the buffer latent is comparable to).
    """

    backbone: str = "rwkv7"
    d_model: int = 64
    n_layers: int = 4
    head_size: int = 16
    pool_hidden: int = 64
    use_buffer: bool = True
    use_dt: bool = True
    dropout: float = 0.0
    dt_max: float = 150.0
    backbone_kwargs: dict[str, Any] = field(default_factory=dict)
    cue_mlp_dim: int = 0
    cue_mlp_width: int = 256
    buffer_proj: str = "auto"
    token_match: bool = False

    def __post_init__(self):
        def bad(name: str, why: str):
            raise ValueError(f"GateConfig.{name} {why}, got {getattr(self, name)!r}")

        if self.backbone not in BACKBONES:
            bad("backbone", f"must be one of {sorted(BACKBONES)}")
        for name in ("d_model", "n_layers", "head_size", "pool_hidden"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                bad(name, "must be a positive integer")
        if self.d_model % self.head_size:
            bad("head_size", f"must divide d_model ({self.d_model})")
        for name in ("use_buffer", "use_dt"):
            if not isinstance(getattr(self, name), bool):
                bad(name, "must be a bool")
        if not isinstance(self.dropout, (int, float)) or not 0.0 <= self.dropout < 1.0:
            bad("dropout", "must lie in [0, 1)")
        if not isinstance(self.dt_max, (int, float)) or not self.dt_max > 0 or not math.isfinite(self.dt_max):
            bad("dt_max", "must be a positive finite number")
        if not isinstance(self.backbone_kwargs, Mapping):
            bad("backbone_kwargs", "must be a mapping")
        if not isinstance(self.token_match, bool):
            bad("token_match", "must be a bool")
        if self.token_match and not self.use_buffer:
            bad("token_match", "needs use_buffer=True")
        if self.buffer_proj not in ("auto", "learned"):
            bad("buffer_proj", "must be 'auto' or 'learned'")
        for name, low in (("cue_mlp_dim", 0), ("cue_mlp_width", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                bad(name, f"must be an integer >= {low}")


class AttentionPool(nn.Module):
    """Masked attention pooling: tokens [..., N, D] + mask [..., N] -> [..., D].

    Masked tokens get zero weight and are zeroed before the sum, so their values (even NaN) never reach the output;
    a row without any valid token pools to zeros.
    """

    def __init__(self, token_dim: int, hidden: int):
        super().__init__()
        self.norm = nn.LayerNorm(token_dim)
        self.score = nn.Sequential(nn.Linear(token_dim, hidden), nn.GELU(), nn.Linear(hidden, 1))

    def normalise(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """LayerNorm of each valid token [..., N, D]; masked tokens are zero vectors (zeroed before the norm too, so
        a NaN there reaches neither the output nor any gradient)."""
        keep = mask.bool().unsqueeze(-1)
        return self.norm(tokens.masked_fill(~keep, 0.0)).masked_fill(~keep, 0.0)

    def pool_normalised(self, h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The softmax-weighted sum of ``normalise``'s output: [..., N, D] -> [..., D]."""
        s = self.score(h).squeeze(-1).masked_fill(~mask.bool(), torch.finfo(h.dtype).min)
        w = torch.softmax(s, dim=-1).unsqueeze(-2)  # [..., 1, N]
        return (w @ h).squeeze(-2)

    def forward(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.pool_normalised(self.normalise(tokens, mask), mask)


def _cosine(u: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Zero-safe cosine over the last axis: the null vector (empty buffer, DROP) gives exactly 0, with finite
    gradients."""
    return (u * b).sum(-1) / (u.norm(dim=-1) * b.norm(dim=-1)).clamp_min(1e-8)


class GateNetwork(nn.Module):
    """Gate policy and value network.

    Args:
        cfg: hyper-parameters.
        token_dim: D of the scene tokens.
        guidance_dim: G of the buffer latent.
        cue_dim: C of the cue vector (0 if none).
        n_actions: size of the action space (3 for QCD, 2 for binary).
    """

    def __init__(self, cfg: GateConfig, token_dim: int, guidance_dim: int, cue_dim: int, n_actions: int):
        super().__init__()
        for name, value, low in (("token_dim", token_dim, 1), ("guidance_dim", guidance_dim, int(cfg.use_buffer)),
                                 ("cue_dim", cue_dim, 0), ("n_actions", n_actions, 1)):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"GateNetwork: {name} must be an integer >= {low}, got {value!r}")
        self.cfg = cfg
        self.token_dim, self.guidance_dim, self.cue_dim, self.n_actions = token_dim, guidance_dim, cue_dim, n_actions
        self.pool = AttentionPool(token_dim, cfg.pool_hidden)
        if cfg.use_buffer:
            if token_dim == guidance_dim and cfg.buffer_proj == "auto":
                self.buffer_proj = nn.Identity()
            else:
                self.buffer_proj = nn.Linear(token_dim, guidance_dim, bias=False)
                if token_dim == guidance_dim:
                    with torch.no_grad():
                        self.buffer_proj.weight.copy_(torch.eye(token_dim))
        if cfg.cue_mlp_dim > cue_dim:
            raise ValueError(f"GateNetwork: cue_mlp_dim={cfg.cue_mlp_dim} exceeds cue_dim={cue_dim}")
        n_cue = cue_dim
        if cfg.cue_mlp_dim:
            w = cfg.cue_mlp_width
            self.cue_mlp = nn.Sequential(nn.Linear(cfg.cue_mlp_dim, w), nn.GELU(), nn.Linear(w, w))
            n_cue = cue_dim - cfg.cue_mlp_dim + w
        n_in = token_dim + int(cfg.use_buffer) + int(cfg.token_match) + int(cfg.use_dt) + n_cue
        self.in_proj = nn.Linear(n_in, cfg.d_model)
        self.dropout = nn.Dropout(cfg.dropout)
        self.backbone: Backbone = build_backbone(
            cfg.backbone, d_model=cfg.d_model, n_layers=cfg.n_layers, head_size=cfg.head_size, **cfg.backbone_kwargs
        )
        self.policy_head = nn.Linear(cfg.d_model, n_actions)
        self.value_head = nn.Linear(cfg.d_model, 1)
        with torch.no_grad():  # near-uniform initial policy
            nn.init.normal_(self.policy_head.weight, std=0.01)
            self.policy_head.bias.zero_()
        self._log_dt_max = math.log1p(cfg.dt_max)

    def features(
        self, tokens: torch.Tensor, mask: torch.Tensor, buffer: torch.Tensor, dt: torch.Tensor, cues: torch.Tensor
    ) -> torch.Tensor:
        """The gate's input feature before projection, for any leading shape S: tokens [*S, N, D], mask [*S, N],
        buffer [*S, G], dt [*S] [frames], cues [*S, C] -> [*S, D + use_buffer + use_dt + C] (with ``cue_mlp_dim`` = K:
        the first K cue channels are replaced by their ``cue_mlp_width``-d MLP encoding)."""
        if tokens.shape[-1] != self.token_dim:
            raise ValueError(f"GateNetwork: tokens have width {tokens.shape[-1]}, expected token_dim={self.token_dim}")
        if cues.shape[-1] != self.cue_dim:
            raise ValueError(f"GateNetwork: cues have width {cues.shape[-1]}, expected cue_dim={self.cue_dim}")
        normed = self.pool.normalise(tokens, mask)  # shared by the pool and the per-token match
        pooled = self.pool.pool_normalised(normed, mask)
        parts = [pooled]
        if self.cfg.use_buffer:
            if buffer.shape[-1] != self.guidance_dim:
                raise ValueError(
                    f"GateNetwork: buffer has width {buffer.shape[-1]}, expected guidance_dim={self.guidance_dim}"
                )
            parts.append(_cosine(self.buffer_proj(pooled), buffer).unsqueeze(-1))
            if self.cfg.token_match:
                parts.append(self._token_match(normed, mask, buffer).unsqueeze(-1))
        if self.cfg.use_dt:
            parts.append((torch.log1p(dt.clamp_min(0)) / self._log_dt_max).unsqueeze(-1))
        if self.cfg.cue_mlp_dim:
            k = self.cfg.cue_mlp_dim
            parts += [self.cue_mlp(cues[..., :k]), cues[..., k:]]
        elif self.cue_dim:
            parts.append(cues)
        return torch.cat(parts, -1)

    def _token_match(self, normed: torch.Tensor, mask: torch.Tensor, buffer: torch.Tensor) -> torch.Tensor:
        """[*S] best cosine between the buffer and any valid token (``normed``: the pool's normalised tokens, through
        Proj); 0 for the null vector or a frame without valid tokens."""
        mask = mask.bool()
        cos = _cosine(self.buffer_proj(normed), buffer.unsqueeze(-2))  # [*S, N]
        best = cos.masked_fill(~mask, -1.0).max(-1).values
        return torch.where(mask.any(-1) & (buffer.norm(dim=-1) > 0), best, torch.zeros_like(best))

    def forward(self, batch: GateBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Sequence mode over whole episodes: -> (logits [B,T,A], values [B,T]). Padding frames come after the valid
        ones, so by causality they do not affect valid frames; mask them in the loss."""
        x = self.features(batch.tokens, batch.mask, batch.buffer, batch.dt, batch.cues)
        h = self.backbone(self.dropout(self.in_proj(x)))
        return self.policy_head(h), self.value_head(h).squeeze(-1)

    def initial_state(self, batch_size: int) -> State:
        """Backbone state before the first frame of ``batch_size`` episodes."""
        return self.backbone.initial_state(batch_size)

    def step(self, frame: GateFrame, state: State) -> tuple[torch.Tensor, torch.Tensor, State]:
        """One frame of B parallel episodes: -> (logits [B,A], values [B], new state). ``state`` is not modified."""
        x = self.features(frame.tokens, frame.mask, frame.buffer, frame.dt, frame.cues)
        h, state = self.backbone.step(self.dropout(self.in_proj(x)), state)
        return self.policy_head(h), self.value_head(h).squeeze(-1), state

    def describe(self) -> dict[str, Any]:
        """Sizes that a checkpoint stores and checks on load (see ``check_compatible``)."""
        return {
            "token_dim": self.token_dim,
            "guidance_dim": self.guidance_dim,
            "cue_dim": self.cue_dim,
            "n_actions": self.n_actions,
            "backbone": self.cfg.backbone,
            "d_model": self.cfg.d_model,
            "n_layers": self.cfg.n_layers,
            "head_size": self.cfg.head_size,
            "use_buffer": self.cfg.use_buffer,
            "use_dt": self.cfg.use_dt,
            **({"cue_mlp_dim": self.cfg.cue_mlp_dim, "cue_mlp_width": self.cfg.cue_mlp_width}
               if self.cfg.cue_mlp_dim else {}),
            "n_params": sum(p.numel() for p in self.parameters()),
        }

    def check_compatible(self, description: Mapping[str, Any]) -> None:
        """Raise ``ValueError`` naming every size in ``description`` (from ``describe()``) that this network lacks."""
        mine = self.describe()
        diff = {k: (v, mine[k]) for k, v in description.items() if k in mine and mine[k] != v}
        if diff:
            detail = ", ".join(f"{k}: checkpoint {a!r} vs network {b!r}" for k, (a, b) in sorted(diff.items()))
            raise ValueError(f"checkpoint does not fit this gate network ({detail})")

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.cfg)
