"""The guidance buffer between the slow and the fast planner.

It holds the last :class:`~asscg.core.protocols.Guidance` and the frame its query was issued at. The gate's
action is *resolved* against the buffer before it is applied, with the action space's rules: while the buffer
is empty the first-frame rule applies (QCD: CACHE becomes QUERY, DROP stays DROP), and a reused buffer older
than ``max_reuse_age`` frames forces a refresh. In a space without a reuse action (one shot) guidance lives
only for the frame whose query produced it.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from .actions import QCD_SPACE, ActionSpace
from .protocols import BufferedGuidance, Guidance


@dataclass(frozen=True)
class Resolution:
    """What the runner does with a gate's proposed action.

    Attributes:
        proposed: the action id the gate chose.
        applied: the action id actually applied after the buffer's rules.
        reason: why they differ ("" when they do not): "empty_buffer" or "max_reuse_age".
    """

    proposed: int
    applied: int
    reason: str = ""

    @property
    def forced(self) -> bool:
        return self.proposed != self.applied


class GuidanceBuffer:
    """Last slow guidance plus the frame its query was issued at.

    Args:
        latent_dim: size G of the guidance latent (0 for a space whose gate reads no buffer).
        max_reuse_age: largest age [frames] at which a cached latent may still be reused; an older buffer forces
            a refresh. ``None`` disables the limit.
        space: the action space whose rules resolve proposals (default QCD).
    """

    def __init__(self, latent_dim: int, max_reuse_age: int | None = None, space: ActionSpace = QCD_SPACE):
        if latent_dim < 0 or (latent_dim == 0 and space.uses_buffer):
            raise ValueError(f"latent_dim must be positive, got {latent_dim}")
        if max_reuse_age is not None and max_reuse_age < 0:
            raise ValueError(f"max_reuse_age must be >= 0 or None, got {max_reuse_age}")
        self.latent_dim = latent_dim
        self.max_reuse_age = max_reuse_age
        self.space = space
        self.null = np.zeros(latent_dim, dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        self._guidance: Guidance | None = None
        self._issued_at: int | None = None

    def snapshot(self) -> "GuidanceBuffer":
        """An independent copy (the stored guidance is immutable; its payload is copied)."""
        return copy.deepcopy(self)

    @property
    def empty(self) -> bool:
        return self._guidance is None

    @property
    def written_at(self) -> int | None:
        """Frame the stored guidance's query was issued at (None when empty)."""
        return self._issued_at

    def age(self, frame: int) -> int | None:
        """Frames since the stored guidance was issued, or ``None`` when empty."""
        return None if self._issued_at is None else frame - self._issued_at

    def expired(self, frame: int) -> bool:
        """True when reusing the buffer at ``frame`` is not allowed (empty, or older than ``max_reuse_age``)."""
        age = self.age(frame)
        return age is None or (self.max_reuse_age is not None and age > self.max_reuse_age)

    def resolve(self, proposed: int, frame: int) -> Resolution:
        """Apply the space's rules to a proposed action at ``frame``."""
        proposed = self.space.check(proposed, where="gate proposal")
        if self.empty:
            applied = self.space.resolve_empty(proposed)
            return Resolution(proposed, applied, "empty_buffer" if applied != proposed else "")
        if proposed == self.space.reuse and self.expired(frame):
            return Resolution(proposed, self.space.costly, "max_reuse_age")
        return Resolution(proposed, proposed)

    def fallback(self, frame: int) -> int:
        """The action applied when a wanted query yields no guidance: reuse while allowed, else the null action."""
        if self.space.uses_buffer and not self.expired(frame):
            return int(self.space.reuse)
        return int(self.space.null)

    def write(self, guidance: Guidance, issued_at: int) -> None:
        """Store ``guidance`` (its latent must have size ``latent_dim``), issued at frame ``issued_at``."""
        latent = np.asarray(guidance.latent)
        if latent.shape != (self.latent_dim,):
            raise ValueError(f"guidance latent has shape {latent.shape}, buffer expects ({self.latent_dim},)")
        self._guidance = guidance
        self._issued_at = int(issued_at)

    def view(self, frame: int) -> BufferedGuidance | None:
        """The stored guidance as the fast planner receives it at ``frame``, or ``None`` when empty (or, in a
        space without reuse, when it was not issued at this frame)."""
        if self._guidance is None or (not self.space.uses_buffer and self._issued_at != frame):
            return None
        g = self._guidance
        return BufferedGuidance(g.latent, self._issued_at, frame - self._issued_at, g.payload, g.intent)

    def read(self, action: int, frame: int) -> BufferedGuidance | None:
        """The guidance the fast planner sees under the applied ``action`` at ``frame`` (``None`` for the null
        action).

        Raises:
            RuntimeError: a non-null action on an empty buffer (the runner resolves actions first: a bug).
        """
        if self.space.check(action) == self.space.null:
            return None
        if self._guidance is None:
            raise RuntimeError("read from an empty guidance buffer; the first-frame rule must resolve it first")
        return self.view(frame)

    def reference(self) -> np.ndarray:
        """The buffer latent the gate compares against (``b_ref``); the null vector when empty."""
        return self.null if self._guidance is None or not self.space.uses_buffer else self._guidance.latent
