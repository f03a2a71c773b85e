"""Temporal backbones of the gate network, behind one interface and a name registry.

A backbone maps a sequence of per-frame feature vectors to a sequence of context vectors of the same width,
causally (output t depends on inputs 0..t only). It runs in two modes that must agree numerically:

- **sequence mode** ``forward(x)`` over a whole (padded) episode, used for training;
- **step mode** ``step(x_t, state)`` one frame at a time with an explicit state, used online.

State is a tuple of tensors, owned by the caller and never modified in place: ``step`` returns a new state,
so a caller may keep an old state and step from it again (the latency benchmark relies on that).

Registered backbones (``BACKBONES``):

- ``rwkv7``: RWKV-7 "x070"; O(1) time and memory per step (the paper's default).
- ``transformer``: causal pre-norm Transformer, parameter-matched to ``rwkv7``; KV-cache step (O(L) per
  step, state grows with L) or full recompute (O(L^2) per step).
- ``mlp``: no temporal context (per-frame residual MLP); empty state.

Every backbone constructor accepts ``(d_model, n_layers, head_size=..., **options)``, so that
``build_backbone(name, d_model=..., n_layers=..., head_size=...)`` works for any registered name.
"""

from __future__ import annotations

from typing import Callable, Sequence, TypeVar

import torch
from torch import nn

State = tuple[torch.Tensor, ...]


class Backbone(nn.Module):
    """Base class of gate backbones.

    Attributes:
        d_model: width of inputs and outputs.
        n_layers: number of blocks.
    """

    d_model: int
    n_layers: int

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Sequence mode, causal, from the zero (initial) state.

        Args:
            x: [B, T, d_model] float32.

        Returns:
            [B, T, d_model] float32.
        """
        raise NotImplementedError

    def initial_state(self, batch_size: int) -> State:
        """The state before the first frame, on the module's device (a tuple of tensors, possibly empty)."""
        raise NotImplementedError

    def step(self, x: torch.Tensor, state: State) -> tuple[torch.Tensor, State]:
        """Step mode: one frame for ``B`` parallel sequences.

        Args:
            x: [B, d_model] float32, the frame's input.
            state: the state after the previous frame (``initial_state`` before the first one).

        Returns:
            (y [B, d_model], new_state). Stepping a sequence frame by frame reproduces ``forward``.
        """
        raise NotImplementedError

    @staticmethod
    def state_nbytes(state: State) -> int:
        """Memory held by ``state`` [bytes]."""
        return sum(t.numel() * t.element_size() for t in state)

    def _param(self) -> torch.Tensor:
        return next(self.parameters())


B = TypeVar("B", bound=type[Backbone])

BACKBONES: dict[str, type[Backbone]] = {}


def register_backbone(name: str) -> Callable[[B], B]:
    """Class decorator adding a backbone to ``BACKBONES`` under ``name``; a duplicate name raises ``KeyError``."""

    def deco(cls: B) -> B:
        if name in BACKBONES:
            raise KeyError(f"backbone {name!r} is already registered (by {BACKBONES[name].__qualname__})")
        BACKBONES[name] = cls
        cls.registry_name = name
        return cls

    return deco


def known_backbones() -> Sequence[str]:
    return sorted(BACKBONES)


def build_backbone(name: str, **kwargs) -> Backbone:
    """Instantiate a registered backbone, e.g. ``build_backbone("rwkv7", d_model=64, n_layers=4, head_size=16)``.

    Raises:
        KeyError: unknown ``name`` (the message lists the known names).
    """
    try:
        cls = BACKBONES[name]
    except KeyError:
        raise KeyError(f"unknown backbone {name!r}; known: {known_backbones()}") from None
    return cls(**kwargs)


# Imported last: the modules register themselves with the decorator defined above.
from . import mlp, rwkv7, transformer  # noqa: E402,F401

__all__ = ["BACKBONES", "Backbone", "State", "build_backbone", "known_backbones", "register_backbone"]
