"""Stage records: a run folder's saved outputs are reused only for the configuration that made them.

Each pipeline stage (the fixed-schedule logs, one SFT gate per seed, one RL gate per algorithm and seed) depends
on some sections of the resolved config. When a stage starts, the values of those sections are recorded in
``OUT/stages.json``; a later command on the same folder reuses (or resumes) the stage only if they are equal.
Otherwise it refuses, naming every differing key, unless ``force`` is set: then the stage's outputs are deleted
and it is recomputed. A stage whose outputs exist without a record (made before records existed, or copied in)
is refused the same way, so a reused folder never yields results of another configuration.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from .io import atomic_write_json

STAGES_FILE = "stages.json"

#: Config keys each stage depends on (dotted prefixes of the resolved config); a later stage includes the
#: keys of the ones it builds on, so a change upstream invalidates everything downstream.
SCHEDULE_KEYS = ("benchmark", "runtime", "collect.split", "collect.strides", "collect.max_per_type")
SFT_KEYS = SCHEDULE_KEYS + ("gate", "sft")
#: The first RL round's behaviour rollouts come from the SFT gate alone, so every algorithm shares them.
BEHAVIOUR_KEYS = SFT_KEYS + ("behaviour", "collect.rollouts", "train.allowed_actions")
RL_KEYS = BEHAVIOUR_KEYS + ("rl", "train.rounds")
#: An untrained gate (the start of an RL-only row) depends on its architecture and the suite's sizes alone; the
#: RL-only rows' stages build on it, not on the schedules or SFT.
INIT_KEYS = ("benchmark", "gate")
RL_ONLY_BEHAVIOUR_KEYS = INIT_KEYS + ("runtime", "collect.split", "collect.max_per_type", "behaviour",
                                      "collect.rollouts", "train.allowed_actions")
RL_ONLY_KEYS = RL_ONLY_BEHAVIOUR_KEYS + ("rl", "train.rounds")


class StageMismatch(ValueError):
    """A run folder's saved stage was made with another configuration (the message names the keys)."""


def _select(config: Mapping[str, Any], keys: Iterable[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in keys:
        node: Any = config
        for part in key.split("."):
            node = node[part]
        out[key] = node
    return json.loads(json.dumps(out, default=str))


def _flatten(value: Any, prefix: str) -> dict[str, Any]:
    if isinstance(value, Mapping):
        flat: dict[str, Any] = {}
        for k, v in value.items():
            flat.update(_flatten(v, f"{prefix}.{k}"))
        return flat or {prefix: {}}
    return {prefix: value}


def _leaves(record: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for key, value in record.items() for k, v in _flatten(value, key).items()}


def differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """``"key: old -> new"`` for every leaf that differs between two recorded configs."""
    a, b = _leaves(old), _leaves(new)
    missing = object()
    return [f"{k}: {a.get(k, missing)!r} -> {b.get(k, missing)!r}".replace(repr(missing), "(absent)")
            for k in sorted(set(a) | set(b)) if a.get(k, missing) != b.get(k, missing)]


class StageBook:
    """The stage records of one run folder.

    Args:
        out: the run folder.
        config: the resolved config as plain data (``asscg.core.config.to_dict``).
        force: recompute a stage whose record differs (its outputs are deleted) instead of refusing.
        defaults: the default config as plain data. A setting a record does not hold was added after the stage
            was made, so the stage was made with its default: it is compared as that default, and a folder stays
            reusable when a new option arrives at the value that reproduces the old behaviour.
    """

    def __init__(self, out: str | Path, config: Mapping[str, Any], force: bool = False,
                 defaults: Mapping[str, Any] | None = None, on_claim: Callable[[], None] | None = None):
        self.out, self.config, self.force, self.defaults = Path(out), config, force, defaults
        self.on_claim = on_claim
        self.path = self.out / STAGES_FILE
        self.records: dict[str, Any] = json.loads(self.path.read_text()) if self.path.is_file() else {}

    def claim(self, stage: str, keys: Sequence[str], outputs: Sequence[Path]) -> None:
        """Check (or record) that ``stage`` belongs to this configuration before it is reused or computed.

        Args:
            outputs: the files and folders the stage writes (deleted under ``force`` when the record differs).

        Raises:
            StageMismatch: the stage was made with other values of ``keys`` (or without a record).
        """
        want = _select(self.config, keys)
        have = self._completed(self.records.get(stage), keys)
        present = [p for p in outputs if p.exists()]
        if not ((have is not None and have == _leaves(want)) or (have is None and not present)):
            why = ("its outputs have no record of the configuration that made them" if have is None
                   else "it was made with " + "; ".join(differences(have, want)))
            if not self.force:
                raise StageMismatch(f"{self.out}: stage {stage!r} cannot be reused: {why}. Rerun with --force to "
                                    "recompute it (its outputs are replaced), or give a new --out")
            for p in present:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        self._record(stage, want)
        if self.on_claim is not None:  # e.g. the run's config.yaml: written once a stage is this config's
            self.on_claim()

    def check(self, stage: str, keys: Sequence[str]) -> None:
        """Refuse to *read* a stage (e.g. evaluate its gate) whose record differs from this configuration."""
        have = self._completed(self.records.get(stage), keys)
        if have is not None and have != _leaves(_select(self.config, keys)):
            raise StageMismatch(f"{self.out}: {stage!r} was trained with "
                                + "; ".join(differences(have, _select(self.config, keys)))
                                + "; evaluate it with its own config (--config RUN/config.yaml) or retrain")

    def _completed(self, have: Mapping[str, Any] | None, keys: Sequence[str]) -> dict[str, Any] | None:
        """A record's leaves, with the settings it predates filled in at their defaults."""
        if have is None:
            return None
        flat = _leaves(have)
        if self.defaults is None:
            return flat
        for key in keys:
            try:
                default = _leaves(_select(self.defaults, [key]))
            except (KeyError, TypeError):
                continue  # a section without defaults (e.g. a suite's own options)
            for k, v in default.items():
                if v == {} or k in flat or any(f.startswith(k + ".") or k.startswith(f + ".") for f in flat):
                    continue
                flat[k] = v
        return flat

    def _record(self, stage: str, want: Mapping[str, Any]) -> None:
        if self.records.get(stage) != want:
            self.records[stage] = dict(want)
            atomic_write_json(self.path, self.records)
