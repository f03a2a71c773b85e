"""The guidance buffer between the slow and the fast planner.

It holds the last guidance latent and the frame it was written at. The gate's action is *resolved* against
the buffer before it is applied: frame 0 (or any frame with an empty buffer) is forced to QUERY, CACHE is
never applied to an empty buffer, and a buffer older than ``max_reuse_age`` frames forces a refresh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .actions import QCD


@dataclass(frozen=True)
class Resolution:
    """What the runner does with a gate's proposed action.

    Attributes:
        proposed: the action the gate chose.
        applied: the action actually applied after the buffer's rules.
        reason: why they differ ("" when they do not): "empty_buffer" or "max_reuse_age".
    """

    proposed: QCD
    applied: QCD
    reason: str = ""

    @property
    def forced(self) -> bool:
        return self.proposed != self.applied


class GuidanceBuffer:
    """Last slow-guidance latent plus its write frame.

    Args:
        latent_dim: size of the guidance latent.
        max_reuse_age: largest age [frames] at which a cached latent may still be used; an older buffer forces
            a QUERY. ``None`` disables the limit.
    """

    def __init__(self, latent_dim: int, max_reuse_age: int | None = None):
        if latent_dim <= 0:
            raise ValueError(f"latent_dim must be positive, got {latent_dim}")
        if max_reuse_age is not None and max_reuse_age < 0:
            raise ValueError(f"max_reuse_age must be >= 0 or None, got {max_reuse_age}")
        self.latent_dim = latent_dim
        self.max_reuse_age = max_reuse_age
        self.null = np.zeros(latent_dim, dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        self._latent: np.ndarray | None = None
        self._written_at: int | None = None

    @property
    def empty(self) -> bool:
        return self._latent is None

    @property
    def written_at(self) -> int | None:
        return self._written_at

    def age(self, frame: int) -> int | None:
        """Frames since the buffer was written, or ``None`` when empty."""
        return None if self._written_at is None else frame - self._written_at

    def resolve(self, proposed: int, frame: int) -> Resolution:
        """Apply the buffer's rules to a proposed action at ``frame``."""
        proposed = QCD(int(proposed))
        if self.empty and proposed != QCD.QUERY:
            return Resolution(proposed, QCD.QUERY, "empty_buffer")
        if proposed == QCD.CACHE and self.max_reuse_age is not None and self.age(frame) > self.max_reuse_age:
            return Resolution(proposed, QCD.QUERY, "max_reuse_age")
        return Resolution(proposed, proposed)

    def write(self, latent: np.ndarray, frame: int) -> None:
        latent = np.asarray(latent, dtype=np.float32)
        if latent.shape != (self.latent_dim,):
            raise ValueError(f"guidance latent has shape {latent.shape}, buffer expects ({self.latent_dim},)")
        if not np.all(np.isfinite(latent)):
            raise ValueError("guidance latent contains NaN or inf")
        self._latent = latent.copy()
        self._written_at = int(frame)

    def read(self, action: int) -> np.ndarray | None:
        """The guidance the fast planner sees under ``action``: the latent, or ``None`` for the null vector (DROP).

        Raises:
            RuntimeError: CACHE/QUERY on an empty buffer (the runner resolves actions first, so this is a bug).
        """
        if QCD(int(action)) == QCD.DROP:
            return None
        if self._latent is None:
            raise RuntimeError("read from an empty guidance buffer; frame 0 must be a QUERY")
        return self._latent

    def reference(self) -> np.ndarray:
        """The buffer latent the gate compares against (``b_ref``); the null vector when empty."""
        return self.null if self._latent is None else self._latent
