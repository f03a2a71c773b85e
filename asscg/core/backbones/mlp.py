"""Per-frame residual MLP backbone: no temporal context (the one-shot binary gate, and a no-memory ablation)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from . import Backbone, State, register_backbone


@register_backbone("mlp")
class MLP(Backbone):
    """``x = x + fc2(gelu(fc1(ln(x))))`` per block, then a final LayerNorm; frames never see each other.

    Args:
        d_model: width C [channels].
        n_layers: number of residual blocks.
        head_size: accepted for a uniform backbone signature; unused (no attention).
        hidden: block hidden width; ``None`` means 4 * d_model.
    """

    def __init__(self, d_model: int = 64, n_layers: int = 2, head_size: int | None = None, hidden: int | None = None):
        super().__init__()
        if d_model <= 0 or n_layers < 1:
            raise ValueError(f"mlp: d_model ({d_model}) must be > 0 and n_layers ({n_layers}) >= 1")
        self.d_model, self.n_layers = d_model, n_layers
        hidden = hidden or 4 * d_model
        self.blocks = nn.ModuleList(
            nn.ModuleDict(
                {"ln": nn.LayerNorm(d_model), "fc1": nn.Linear(d_model, hidden), "fc2": nn.Linear(hidden, d_model)}
            )
            for _ in range(n_layers)
        )
        self.ln_out = nn.LayerNorm(d_model)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B,T,C] (or [B,C]) -> same shape; each frame independently."""
        for blk in self.blocks:
            x = x + blk["fc2"](F.gelu(blk["fc1"](blk["ln"](x))))
        return self.ln_out(x)

    def initial_state(self, batch_size: int) -> State:
        return ()

    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        return self.forward(x), ()
