"""Versioned scene manifests (``configs/nuplan_like/manifests/{train,val,hard20}.json``): loading and writing.

Format::

    {"benchmark": "nuplan_like", "generator_version": "nl-1", "split": "train",
     "scenes": [{"scene_id": "changing_lane/0", "scenario_type": "changing_lane", "seed": 0}, ...],
     ... optional extras: "pool_per_type", "keep_per_type", "selected_by", "note"}

Loading a manifest whose ``generator_version`` differs from the code's raises :class:`ManifestError` (the seeds
would describe other scenes). Seeds: train 0.., val 10000.., hard20 pool 20000... The builders are in
:mod:`asscg.adapters.nuplan_like.tools.splits`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

from asscg.core.protocols import Scenario

from .paths import CONFIG_DIR
from .world.scenarios import GENERATOR_VERSION, SCENARIO_TYPES, UnknownScenarioType, check_type

BENCHMARK = "nuplan_like"
SPLIT_SEED_BASE = {"train": 0, "val": 10_000, "hard20": 20_000}
DEFAULT_MANIFEST_DIR = CONFIG_DIR / "manifests"


class ManifestError(ValueError):
    """A manifest is missing, malformed, for another benchmark, or for another generator version."""


def manifest_path(split_or_path: str, manifest_dir: str | os.PathLike | None = None) -> Path:
    p = Path(split_or_path)
    if p.suffix == ".json" or p.exists():
        return p
    return Path(manifest_dir or DEFAULT_MANIFEST_DIR) / f"{split_or_path}.json"


def load_manifest(split_or_path: str, max_per_type: int | None = None,
                  manifest_dir: str | os.PathLike | None = None) -> list[Scenario]:
    """Scenarios of a split name ("train", "val", "hard20") or a manifest file, in file order.

    Args:
        max_per_type: keep the first N scenes of each type (quick runs).
    """
    path = manifest_path(split_or_path, manifest_dir)
    where = f"manifest {path}"
    if not path.is_file():
        raise ManifestError(f"{where}: file not found (split names: train, val, hard20, or a .json path)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ManifestError(f"{where}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ManifestError(f"{where}: top level must be an object")
    for key, kind in (("benchmark", str), ("generator_version", str), ("split", str), ("scenes", list)):
        if key not in data:
            raise ManifestError(f"{where}: missing field {key!r}")
        if not isinstance(data[key], kind):
            raise ManifestError(f"{where}: field {key!r} must be a {kind.__name__}, got {type(data[key]).__name__}")
    if data["benchmark"] != BENCHMARK:
        raise ManifestError(f"{where}: field 'benchmark' is {data['benchmark']!r}, expected {BENCHMARK!r}")
    if data["generator_version"] != GENERATOR_VERSION:
        raise ManifestError(
            f"{where}: generator_version {data['generator_version']!r} differs from the code's "
            f"{GENERATOR_VERSION!r}: its seeds describe other scenes; rebuild it with "
            f"`python -m asscg.adapters.nuplan_like.tools.splits {data['split']}`")
    if max_per_type is not None and (not isinstance(max_per_type, int) or max_per_type < 1):
        raise ManifestError(f"{where}: max_per_type must be a positive int, got {max_per_type!r}")
    out, per_type, seen = [], {}, set()
    for i, scene in enumerate(data["scenes"]):
        fld = f"{where}: scenes[{i}]"
        if not isinstance(scene, dict):
            raise ManifestError(f"{fld} must be an object")
        for key, kind in (("scene_id", str), ("scenario_type", str), ("seed", int)):
            if key not in scene:
                raise ManifestError(f"{fld}: missing field {key!r}")
            if not isinstance(scene[key], kind) or isinstance(scene[key], bool):
                raise ManifestError(f"{fld}.{key} must be a {kind.__name__}, got {scene[key]!r}")
        if scene["seed"] < 0:
            raise ManifestError(f"{fld}.seed must be >= 0, got {scene['seed']}")
        try:
            check_type(scene["scenario_type"], where=f"{fld}.scenario_type")
        except UnknownScenarioType as exc:
            raise ManifestError(str(exc)) from None
        if scene["scene_id"] in seen:
            raise ManifestError(f"{fld}.scene_id {scene['scene_id']!r} is duplicated")
        seen.add(scene["scene_id"])
        n = per_type.get(scene["scenario_type"], 0)
        if max_per_type is not None and n >= max_per_type:
            continue
        per_type[scene["scenario_type"]] = n + 1
        out.append(Scenario(scene["scene_id"], scene["scenario_type"], int(scene["seed"]), data["split"],
                            {"generator_version": GENERATOR_VERSION}))
    return out


def seeds_split(n_per_type: int, base: int = 0, types: Sequence[str] = SCENARIO_TYPES, split: str = "seeds",
                max_per_type: int | None = None) -> list[Scenario]:
    n = min(n_per_type, max_per_type) if max_per_type else n_per_type
    return [Scenario(f"{t}/{base + i}", t, base + i, split, {"generator_version": GENERATOR_VERSION})
            for t in types for i in range(n)]


def write_manifest(path: str | os.PathLike, split: str, scenes: Sequence[Scenario], **extra) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"benchmark": BENCHMARK, "generator_version": GENERATOR_VERSION, "split": split, **extra,
            "scenes": [{"scene_id": s.scene_id, "scenario_type": s.scenario_type, "seed": int(s.seed)} for s in scenes]}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)
    return path
