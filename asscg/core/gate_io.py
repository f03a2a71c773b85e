"""Tensor batches the gate network consumes: whole episodes (sequence mode) or one frame (step mode)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from .protocols import GateInput
from .records import EpisodeArrays


@dataclass
class GateBatch:
    """A padded batch of B episodes of up to T frames.

    Attributes:
        tokens: [B, T, N, D] float32.
        mask: [B, T, N] bool valid tokens (padded frames get one valid zero token so pooling stays finite).
        buffer: [B, T, G] float32 buffer latent b_ref.
        dt: [B, T] float32 frames since the last query (the network log-scales it).
        cues: [B, T, C] float32.
        valid: [B, T] bool, False on padding frames.
    """

    tokens: torch.Tensor
    mask: torch.Tensor
    buffer: torch.Tensor
    dt: torch.Tensor
    cues: torch.Tensor
    valid: torch.Tensor

    def to(self, device) -> "GateBatch":
        return GateBatch(*(getattr(self, f).to(device) for f in ("tokens", "mask", "buffer", "dt", "cues", "valid")))

    @classmethod
    def from_episodes(cls, episodes: Sequence[EpisodeArrays]) -> "GateBatch":
        if not episodes:
            raise ValueError("cannot batch zero episodes")
        b = len(episodes)
        t = max(e.n_frames for e in episodes)
        n = max(e.tokens.shape[1] for e in episodes)
        d = episodes[0].tokens.shape[2]
        g = episodes[0].buffer.shape[1]
        c = episodes[0].cues.shape[1]
        tokens = np.zeros((b, t, n, d), np.float32)
        mask = np.zeros((b, t, n), bool)
        mask[:, :, 0] = True
        buffer = np.zeros((b, t, g), np.float32)
        dt = np.zeros((b, t), np.float32)
        cues = np.zeros((b, t, c), np.float32)
        valid = np.zeros((b, t), bool)
        for i, e in enumerate(episodes):
            L, ni = e.n_frames, e.tokens.shape[1]
            if e.tokens.shape[2] != d or e.buffer.shape[1] != g or e.cues.shape[1] != c:
                raise ValueError(f"episode {e.episode_id} has feature sizes that differ from the rest of the batch")
            tokens[i, :L, :ni] = e.tokens
            mask[i, :L] = False
            mask[i, :L, :ni] = e.mask
            buffer[i, :L] = e.buffer
            dt[i, :L] = e.dt
            cues[i, :L] = e.cues
            valid[i, :L] = True
        return cls(*(torch.from_numpy(x) for x in (tokens, mask, buffer, dt, cues, valid)))


@dataclass
class GateFrame:
    """One frame for B parallel episodes (step mode): the ``GateBatch`` fields without the T axis."""

    tokens: torch.Tensor
    mask: torch.Tensor
    buffer: torch.Tensor
    dt: torch.Tensor
    cues: torch.Tensor

    @classmethod
    def stack(cls, inputs: Sequence[GateInput]) -> "GateFrame":
        """One frame of B episodes from their gate inputs (same token count and sizes)."""
        return cls(
            tokens=torch.from_numpy(np.stack([i.tokens.tokens for i in inputs]).astype(np.float32, copy=False)),
            mask=torch.from_numpy(np.stack([i.tokens.mask for i in inputs])),
            buffer=torch.from_numpy(np.stack([np.asarray(i.buffer_latent, np.float32) for i in inputs])),
            dt=torch.tensor([float(i.dt) for i in inputs]),
            cues=torch.from_numpy(np.stack([np.asarray(i.cues.vector, np.float32) for i in inputs])),
        )

    @classmethod
    def from_input(cls, inp: GateInput) -> "GateFrame":
        return cls(
            tokens=torch.from_numpy(np.ascontiguousarray(inp.tokens.tokens))[None],
            mask=torch.from_numpy(np.ascontiguousarray(inp.tokens.mask))[None],
            buffer=torch.from_numpy(np.asarray(inp.buffer_latent, np.float32))[None],
            dt=torch.tensor([float(inp.dt)]),
            cues=torch.from_numpy(np.asarray(inp.cues.vector, np.float32))[None],
        )
