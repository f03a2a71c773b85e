"""Scene shards: one Parquet shard per (split, scenario type) plus a versioned JSON manifest per split.

Layout: ``<root>/<nuplan_like GENERATOR_VERSION>_<NAVSIM_LIKE_VERSION>/<split>/{manifest.json, <type>.parquet}``.
The manifest records both versions, the seeds and t0 frames, and each shard's scene ids and sha256. Loading
refuses a manifest written under other versions and a shard that is missing or whose checksum differs.
Generation is resumable: shards already listed (and present) are kept. Writes are atomic (``asscg.core.io``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import pyarrow as pa
import pyarrow.parquet as pq

from asscg.adapters.nuplan_like import world as nl_world
from asscg.adapters.nuplan_like.paths import cache_root
from asscg.core.io import atomic_write, atomic_write_json, sha256_file

from . import NAVSIM_LIKE_VERSION
from .scene import Scene

ROOT_ENV = "ASSCG_NAVSIM_SCENES"


class SceneStoreError(RuntimeError):
    """A manifest or shard is missing, corrupt, or from another generator version."""


def versions() -> dict[str, str]:
    """The versions a manifest is keyed on (nuplan_like generator + navsim_like format)."""
    return {"nuplan_like_generator_version": nl_world.GENERATOR_VERSION, "navsim_like_version": NAVSIM_LIKE_VERSION}


def default_root() -> Path:
    return Path(os.environ.get(ROOT_ENV) or cache_root() / "navsim_like" / "scenes")


@dataclass(frozen=True)
class SplitSpec:
    """Seeds of a generated split: for every scenario type, seeds ``seed0 .. seed0 + n_seeds - 1``, each rollout
    snapshotted at ``t0_frames``."""

    name: str
    seed0: int
    n_seeds: int
    t0_frames: tuple[int, ...] = tuple(range(10, 101, 10))  # 10 snapshots 1 s apart per 15 s rollout
    types: tuple[str, ...] = nl_world.SCENARIO_TYPES


class SceneStore:
    """Read and write the scene shards of one version directory."""

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = Path(root) if root else default_root()
        v = versions()
        self.dir = self.root / f"{v['nuplan_like_generator_version']}_{v['navsim_like_version']}"

    def manifest_path(self, split: str) -> Path:
        return self.dir / split / "manifest.json"

    def manifest(self, split: str) -> dict:
        path = self.manifest_path(split)
        if not path.is_file():
            raise SceneStoreError(f"navsim_like: no manifest for split {split!r} at {path}; generate the scenes first "
                                  "(asscg demo --benchmark navsim_like, or asscg.adapters.navsim_like.store.generate_split)")
        man = json.loads(path.read_text())
        want = versions()
        have = {k: man.get(k) for k in want}
        if have != want:
            raise SceneStoreError(f"navsim_like: manifest {path} was generated under {have}, this code is {want}; "
                                  "regenerate the scenes")
        return man

    def generate(self, spec: SplitSpec, progress: bool = True,
                 make: Callable[[str, int, tuple], list[Scene]] | None = None, workers: int = 1) -> dict:
        """Generate (or complete) a split; returns its manifest. ``workers`` > 1 runs rollouts in that many
        processes (scenes come back as their npz blobs)."""
        from .generate import scenes_of_rollout

        pool = None
        if make is None and workers > 1:
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(workers)
        make = make or scenes_of_rollout
        path = self.manifest_path(spec.name)
        man = json.loads(path.read_text()) if path.is_file() else None
        if man is None or {k: man.get(k) for k in versions()} != versions() or man.get("spec") != _spec_dict(spec):
            man = {**versions(), "split": spec.name, "spec": _spec_dict(spec), "shards": {}}
        todo = [t for t in spec.types if t not in man["shards"] or not (path.parent / man["shards"][t]["file"]).is_file()]
        bar = None
        if progress and todo:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(todo) * spec.n_seeds, desc=f"scenes {spec.name}", unit="rollout")
        for stype in todo:
            scenes = []
            seeds = [spec.seed0 + k for k in range(spec.n_seeds)]
            if pool is not None:
                futures = [pool.submit(_rollout_blobs, stype, sd, spec.t0_frames) for sd in seeds]
                for fut in futures:
                    scenes += [Scene.from_bytes(b) for b in fut.result()]
                    if bar:
                        bar.update(1)
            else:
                for sd in seeds:
                    scenes += make(stype, sd, spec.t0_frames)
                    if bar:
                        bar.update(1)
            file = f"{stype}.parquet"
            write_shard(path.parent / file, scenes)
            man["shards"][stype] = {"file": file, "sha256": sha256_file(path.parent / file),
                                    "scene_ids": [s.scene_id for s in scenes]}
            atomic_write_json(path, man)  # after every shard: an interrupted generation resumes here
        if bar:
            bar.close()
        if pool is not None:
            pool.shutdown()
        if not path.is_file():
            atomic_write_json(path, man)
        return man

    def scene_ids(self, split: str) -> list[str]:
        man = self.manifest(split)
        if "subset_of" in man:
            return list(man["scene_ids"])
        return [sid for t in sorted(man["shards"]) for sid in man["shards"][t]["scene_ids"]]

    def load(self, split: str) -> dict[str, Scene]:
        """All scenes of a split, by id (a subset split such as navhard reads its parent's shards)."""
        man = self.manifest(split)
        if "subset_of" in man:
            parent = self.load(man["subset_of"])
            missing = [s for s in man["scene_ids"] if s not in parent]
            if missing:
                raise SceneStoreError(f"navsim_like: split {split!r} lists scenes absent from {man['subset_of']!r}: "
                                      f"{missing[:3]}")
            return {s: parent[s] for s in man["scene_ids"]}
        out = {}
        for stype in sorted(man["shards"]):
            info = man["shards"][stype]
            for sc in read_shard(self.manifest_path(split).parent / info["file"], info["sha256"]):
                out[sc.scene_id] = sc
        return out

    def write_subset(self, name: str, parent: str, scene_ids: Sequence[str], meta: dict | None = None) -> Path:
        """A split that lists scenes of another split (e.g. navhard of navtest), as a versioned manifest."""
        path = self.manifest_path(name)
        atomic_write_json(path, {**versions(), "split": name, "subset_of": parent, "scene_ids": list(scene_ids),
                                 **(meta or {})})
        return path


def _rollout_blobs(stype: str, seed: int, t0_frames: tuple) -> list[bytes]:
    """Worker side of a parallel generation: the scenes of one rollout as npz blobs."""
    import torch

    torch.set_num_threads(1)
    from .generate import scenes_of_rollout

    return [s.to_bytes() for s in scenes_of_rollout(stype, seed, t0_frames)]


def _spec_dict(spec: SplitSpec) -> dict:
    return {"seed0": spec.seed0, "n_seeds": spec.n_seeds, "t0_frames": list(spec.t0_frames), "types": list(spec.types)}


def write_shard(path: Path, scenes: Sequence[Scene]) -> Path:
    table = pa.table({
        "scene_id": [s.scene_id for s in scenes],
        "scenario_type": [s.scenario_type for s in scenes],
        "seed": pa.array([s.seed for s in scenes], pa.int64()),
        "t0_frame": pa.array([s.t0_frame for s in scenes], pa.int64()),
        "blob": pa.array([s.to_bytes() for s in scenes], pa.binary()),
    })
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def read_shard(path: Path, sha256: str | None = None) -> list[Scene]:
    if not path.is_file():
        raise SceneStoreError(f"navsim_like: scene shard {path} is missing (listed in its manifest); regenerate it")
    if sha256 is not None and sha256_file(path) != sha256:
        raise SceneStoreError(f"navsim_like: scene shard {path} does not match its manifest checksum; regenerate it")
    table = pq.read_table(path)
    return [Scene.from_bytes(b) for b in table.column("blob").to_pylist()]
