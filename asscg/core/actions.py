"""Gate action spaces as values: what the trainer, runner, policies, report and checkpoints read.

``QCD`` is the closed-loop space of the paper (section 4.4): QUERY refreshes the guidance buffer, CACHE reuses
it, DROP hides it behind the null vector. ``BINARY`` is the one-shot space: FAST (the fast branch alone) or
SLOW (run the slow branch and use its output). Action ids are stable integers: they are what logs, labels and
checkpoints store.

An :class:`ActionSpace` names its members and says which action is the costly one (it calls the slow planner
and pays ``lambda_call``), which one shows the fast planner no guidance, whether guidance is kept in a buffer
between frames, and what an empty buffer does to a proposal (the first-frame rule).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Mapping


class QCD(IntEnum):
    QUERY = 0
    CACHE = 1
    DROP = 2


class Binary(IntEnum):
    FAST = 0
    SLOW = 1


@dataclass(frozen=True)
class ActionSpace:
    """A gate's action space.

    Attributes:
        name: stable id stored in checkpoints and results ("qcd", "binary").
        members: action names in id order.
        costly: the action that calls the slow planner (and is charged ``lambda_call``).
        null: the action that shows the fast planner no guidance (the null vector).
        reuse: the action that reuses buffered guidance, or None when guidance lives only for the frame that
            queried it (no buffer between frames).
        on_empty: how a proposal resolves while the buffer is empty (before the first successful query): the
            first-frame rule. An action missing here resolves to itself.
        first_action: the only action a learned gate may propose while the buffer is empty, or None for no
            restriction. (QCD: a learned gate starts by querying; a fixed row like ``never`` may still DROP.)
    """

    name: str
    members: tuple[str, ...]
    costly: int
    null: int
    reuse: int | None = None
    on_empty: Mapping[int, int] | None = None
    first_action: int | None = None

    def __post_init__(self):
        n = len(self.members)
        if n < 2 or len(set(self.members)) != n:
            raise ValueError(f"ActionSpace {self.name!r}: members must be >= 2 distinct names, got {self.members}")
        for field_name in ("costly", "null", "reuse", "first_action"):
            value = getattr(self, field_name)
            if value is not None and not 0 <= int(value) < n:
                raise ValueError(f"ActionSpace {self.name!r}: {field_name}={value} is not an action id (0..{n - 1})")
        if self.costly == self.null:
            raise ValueError(f"ActionSpace {self.name!r}: the costly and the null action must differ")
        object.__setattr__(self, "on_empty", dict(self.on_empty or {}))

    def __len__(self) -> int:
        return len(self.members)

    @property
    def n(self) -> int:
        return len(self.members)

    @property
    def uses_buffer(self) -> bool:
        """True when guidance is kept between frames (there is a reuse action)."""
        return self.reuse is not None

    def check(self, action: int, *, where: str = "action") -> int:
        """``action`` as an int, or a ValueError naming ``where`` when it is not an id of this space."""
        a = int(action)
        if not 0 <= a < self.n:
            raise ValueError(f"{where}: {action!r} is not an action of the {self.name!r} space {self.members}")
        return a

    def resolve_empty(self, action: int) -> int:
        """The first-frame rule: what ``action`` becomes while the buffer is empty."""
        a = self.check(action)
        return int(self.on_empty.get(a, a))

    def action_name(self, action: int) -> str:
        return self.members[self.check(action)]


#: Closed loop. CACHE on an empty buffer is a QUERY (there is nothing to reuse); DROP stays DROP, so a row that
#: never queries (``never``, the paper's All-Drop) makes no slow call at all.
QCD_SPACE = ActionSpace("qcd", tuple(a.name for a in QCD), costly=int(QCD.QUERY), null=int(QCD.DROP),
                        reuse=int(QCD.CACHE), on_empty={int(QCD.CACHE): int(QCD.QUERY)},
                        first_action=int(QCD.QUERY))
#: One shot: no buffer; SLOW runs the slow branch for this scene only.
BINARY_SPACE = ActionSpace("binary", tuple(a.name for a in Binary), costly=int(Binary.SLOW), null=int(Binary.FAST))

ACTION_SPACES: dict[str, ActionSpace] = {s.name: s for s in (QCD_SPACE, BINARY_SPACE)}


def action_space(name: str) -> ActionSpace:
    """Look an action space up by its stored name (``"qcd"`` or ``"binary"``)."""
    try:
        return ACTION_SPACES[name]
    except KeyError:
        raise KeyError(f"unknown action space {name!r}; known: {sorted(ACTION_SPACES)}") from None
