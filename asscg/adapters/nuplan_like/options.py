"""``benchmark.options`` of the ``nuplan_like`` suite (a light module: the registry imports it at start-up)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NuplanLikeConfig:
    """Benchmark options.

    Attributes:
        simulation_frequency: physics rate [Hz], 10 or 20.
        cache_dir: expert-rollout cache folder (default ``cache_root() / "nuplan_like" / "expert"``).
        use_cache: read/write the expert cache (False: recompute in memory, per process).
        reject_background_collisions: regenerate scenes whose background vehicles collide near the ego.
        max_attempts: attempts per seed before accepting a scene anyway (flagged in its record).
        manifest_dir: folder of ``train.json`` / ``val.json`` / ``hard20.json`` (default: the repository's
            ``configs/nuplan_like/manifests``).
        max_per_type: keep only the first N scenes of each type of a split.
    """

    simulation_frequency: int = 10
    cache_dir: str | None = None
    use_cache: bool = True
    reject_background_collisions: bool = True
    max_attempts: int = 8
    manifest_dir: str | None = None
    max_per_type: int | None = None

    def __post_init__(self):
        if self.simulation_frequency not in (10, 20):
            raise ValueError(f"simulation_frequency must be 10 or 20 [Hz], got {self.simulation_frequency}")
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")
        if self.max_per_type is not None and self.max_per_type < 1:
            raise ValueError(f"max_per_type must be >= 1 or null, got {self.max_per_type}")
