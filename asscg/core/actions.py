"""Gate action spaces.

``QCD`` is the closed-loop space of the paper (section 4.4): QUERY refreshes the guidance buffer, CACHE
reuses it, DROP hides it behind the null vector. ``BINARY`` is the one-shot space (FAST or SLOW branch).
Action ids are stable integers: they are what logs, labels and checkpoints store.
"""

from __future__ import annotations

from enum import IntEnum


class QCD(IntEnum):
    QUERY = 0
    CACHE = 1
    DROP = 2


class Binary(IntEnum):
    FAST = 0
    SLOW = 1


ACTION_SPACES: dict[str, type[IntEnum]] = {"qcd": QCD, "binary": Binary}


def action_space(name: str) -> type[IntEnum]:
    """Look an action space up by name (``"qcd"`` or ``"binary"``)."""
    try:
        return ACTION_SPACES[name]
    except KeyError:
        raise KeyError(f"unknown action space {name!r}; known: {sorted(ACTION_SPACES)}") from None


def action_space_name(space: type[IntEnum]) -> str:
    for name, value in ACTION_SPACES.items():
        if value is space:
            return name
    raise KeyError(f"{space!r} is not a registered action space")
