"""Where ``nuplan_like`` keeps its files: the on-disk cache (expert rollouts, pool scores, training data) and the
repository's configs (split manifests, fast-planner weights). The lowest module of the adapter: it imports nothing
of it."""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "ASSCG_CACHE"
CONFIG_DIR = Path(__file__).resolve().parents[3] / "configs" / "nuplan_like"


def cache_root() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "asscg")
