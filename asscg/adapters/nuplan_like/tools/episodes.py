"""Episode files (format, writing and reading: :mod:`asscg.adapters.nuplan_like.episode_file`): re-scoring.

:func:`rescore_episode` rebuilds the scene's map from (type, seed, attempt) and re-scores a file with the metrics,
which must reproduce the stored score.
"""

from __future__ import annotations

from pathlib import Path

from asscg.core.protocols import Scenario

from ..benchmark import NuplanLikeBenchmark
from ..episode_file import episode_states_from_table, read_episode
from ..metrics import METRIC_VERSION, score_states
from ..world.scenarios import GENERATOR_VERSION, generate
from ..world.world import lane_map_from_lanes, sample_network


def rescore_episode(path: str | Path, cache_dir: str | None = None) -> float:
    """Re-score an episode file: rebuild its scene's map from (type, seed, attempt), take the expert rollout from
    the expert cache (computing it if absent), and apply the metrics to the file's states. Returns 0-100.

    Raises ``ValueError`` for a file of another generator version (the scene cannot be rebuilt) or another
    ``metric_version`` (its rows hold another convention's states)."""
    table, meta = read_episode(path)
    if meta.get("generator_version") != GENERATOR_VERSION:
        raise ValueError(f"{path}: generator_version {meta.get('generator_version')!r} differs from the code's "
                         f"{GENERATOR_VERSION!r}; the scene cannot be rebuilt")
    version = meta.get("metric_version", "nm-1")  # files without it predate the version (schema 1)
    if version != METRIC_VERSION:
        raise ValueError(f"{path}: written under metric_version {version!r}, the code scores with "
                         f"{METRIC_VERSION!r} (other states are scored, with another acceleration convention); "
                         "its stored score cannot be reproduced: rerun the episode")
    setup = generate(meta["scenario_type"], int(meta["seed"]), int(meta["attempt"]))
    lane_map = lane_map_from_lanes(sample_network(setup), setup)
    bench = NuplanLikeBenchmark(cache_dir=cache_dir)
    rec = bench.expert_record(Scenario(meta["scene_id"], meta["scenario_type"], int(meta["seed"]), "rescore"))
    return score_states(episode_states_from_table(table), lane_map, rec.ego).score


__all__ = ["rescore_episode"]
