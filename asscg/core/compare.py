"""``asscg compare``: the rows of several ``results.json`` files (same benchmark and split) in one table.

Its settings are a small typed config (:class:`CompareConfig`), filled like every other command's from
``--config FILE`` (a YAML mapping of these keys) and ``key=value`` overrides (``rows=[always,sft_grpo]``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

LABELS = ("folder", "none")


@dataclass
class CompareConfig:
    """What ``asscg compare`` keeps and how it names rows.

    Attributes:
        rows: policy rows to keep (None = all).
        label: "folder" prefixes each row with its results file's folder name when several files are merged
            (``runA:sft_grpo``); "none" keeps the row names (they must then be unique).
        plot: also draw ``score_vs_compute.png``.
    """

    rows: tuple[str, ...] | None = None
    label: str = "folder"
    plot: bool = True

    def __post_init__(self):
        if self.label not in LABELS:
            raise ValueError(f"label must be one of {LABELS}, got {self.label!r}")


def merge_results(paths: Sequence[str | Path], cfg: CompareConfig = CompareConfig()) -> dict[str, Any]:
    """One results mapping holding the kept rows of every file.

    Raises:
        ValueError: a file cannot be read, its benchmark/split differs from the first one's, or (``label="none"``)
            two kept rows share a name; the message names the file.
    """
    merged: dict[str, Any] | None = None
    keep = None if cfg.rows is None else set(cfg.rows)
    for path in paths:
        try:
            data = json.loads(Path(path).read_text())
            bench, split, rows = data["benchmark"], data["split"], data["rows"]
        except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise ValueError(f"{path}: cannot read results ({type(exc).__name__}: {exc})") from None
        if merged is None:
            merged = {"benchmark": bench, "split": split, "rows": []}
        elif (bench, split) != (merged["benchmark"], merged["split"]):
            raise ValueError(f"{path}: benchmark/split {bench}/{split} differs from "
                             f"{merged['benchmark']}/{merged['split']}")
        tag = Path(path).parent.name
        for r in rows:
            if keep is None or r["policy"] in keep:
                name = r["policy"] if len(paths) == 1 or cfg.label == "none" else f"{tag}:{r['policy']}"
                if cfg.label == "none" and any(x["policy"] == name for x in merged["rows"]):
                    raise ValueError(f"{path}: row {name!r} is in an earlier file too; use label=folder")
                merged["rows"].append({**r, "policy": name})
    if merged is None:
        raise ValueError("compare: give at least one results.json")
    return merged
