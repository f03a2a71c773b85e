"""Finished evaluation episodes on disk, keyed by everything that made them, so an evaluation resumes.

An evaluation of hundreds of closed-loop scenes under a dozen rows takes hours; killed halfway, it should not start
again from nothing. :class:`EpisodeCache` stores each finished :class:`~asscg.core.records.EpisodeRecord`
under a key: the sha256 of its task as plain data (suite, options, adapter options, policy, scene, seeds,
runtime), of the gate checkpoint's weights for a learned row, and of the run's ``context`` (the suite's assets,
e.g. the planner's weights hash, and the package version). A changed setting, retrained gate or replaced planner
gives other keys, so a reused folder never yields the episodes of another configuration; it just recomputes.

Layout: ``DIR/part-NNNNN.parquet``, one file per stored batch (written atomically), columns ``key`` and
``record`` (the episode as JSON without the feature arrays, which evaluation does not keep). Failed episodes
are not stored: a failure may be transient (a killed worker), so it is retried.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any, Iterable, Mapping

from .checkpoint import read_checkpoint_meta
from .data import read_table, write_table
from .protocols import ScoreBreakdown
from .records import EpisodeRecord, FrameRecord

_ARRAYS = ("tokens", "mask", "buffer_latent", "cues")  # features: not kept by evaluation episodes


def _plain(value: Any) -> Any:
    return json.loads(json.dumps(value, default=str, sort_keys=True))


def task_key(task: Any, context: Mapping[str, Any] | None = None) -> str:
    """The sha256 naming ``task``'s episode: the task's fields (a learned row's checkpoint by the sha256 of its
    weights instead of its path) and ``context`` (what the task's fields do not name, e.g. the suite's assets)."""
    data = {"task": _plain(dataclasses.asdict(task)), "context": _plain(dict(context or {}))}
    stem = task.policy.checkpoint  # "" for a non-learned row
    if stem:  # the weights, not where they lie: a moved run folder keeps its episodes
        data["task"]["policy"]["checkpoint"] = read_checkpoint_meta(stem)["safetensors_sha256"]
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def episode_to_json(ep: EpisodeRecord) -> str:
    frames = []
    for f in ep.frames:
        d = dataclasses.asdict(f)
        for k in _ARRAYS:
            if d.pop(k) is not None:
                raise ValueError(f"episode {ep.episode_id}: frame {f.frame} keeps feature array {k!r}; only "
                                 "episodes without features are cached")
        d["probs"] = list(d["probs"])
        frames.append(d)
    r = ep.result
    result = {"score": float(r.score), "components": dict(r.components), "failed": bool(r.failed),
              "reason": r.reason}
    head = {k: getattr(ep, k) for k in ("episode_id", "scene_id", "scenario_type", "split", "policy", "rollout",
                                        "seed")}
    return json.dumps({**head, "frames": frames, "result": result, "meta": _plain(ep.meta)})


def episode_from_json(text: str) -> EpisodeRecord:
    d = json.loads(text)
    frames = [FrameRecord(**{**f, "probs": tuple(f["probs"])}) for f in d.pop("frames")]
    return EpisodeRecord(**{**d, "frames": frames, "result": ScoreBreakdown(**d.pop("result"))})


class EpisodeCache:
    """The finished episodes under one folder (see the module docstring).

    Args:
        root: the folder (created on the first store).
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._parts = sorted(self.root.glob("part-*.parquet"))
        self._records: dict[str, str] = {}
        for p in self._parts:
            for row in read_table(p):
                self._records[row["key"]] = row["record"]

    def __len__(self) -> int:
        return len(self._records)

    def __contains__(self, key: str) -> bool:
        return key in self._records

    def get(self, key: str) -> EpisodeRecord:
        return episode_from_json(self._records[key])

    def put(self, items: Iterable[tuple[str, EpisodeRecord]]) -> int:
        """Store the finished (not failed) episodes of ``items`` as one new part; returns how many were stored."""
        rows = [{"key": k, "record": episode_to_json(ep)} for k, ep in items
                if not ep.failed and k not in self._records]
        if not rows:
            return 0
        self.root.mkdir(parents=True, exist_ok=True)
        n = int(self._parts[-1].stem.split("-")[1]) + 1 if self._parts else 0
        path = write_table(self.root / f"part-{n:05d}.parquet", rows)
        self._parts.append(path)
        self._records.update((r["key"], r["record"]) for r in rows)
        return len(rows)
