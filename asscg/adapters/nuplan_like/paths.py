"""Where ``nuplan_like`` keeps its files: the on-disk cache (expert rollouts, pool scores, training data) and the
repository's configs (split manifests, fast-planner weights). The lowest module of the adapter: it imports nothing
of it."""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "ASSCG_CACHE"
CONFIG_DIR = Path(__file__).resolve().parents[3] / "configs" / "nuplan_like"
DRIVING_LM_DIR = CONFIG_DIR / "weights" / "driving_lm"
"""The built-in driving LM's checkpoint directory (``python -m asscg.adapters.nuplan_like.llm.distill``; what
``asscg serve-slow`` serves without ``--model``: the suite declares it)."""
DRIVING_LM_NAME = "driving-lm"
"""The id the built-in driving LM is served under (``BackendConfig.model``'s default)."""


def cache_root() -> Path:
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "asscg")
