"""Rollout logs: Parquet shards of per-frame rows plus a manifest, written atomically and resumable.

Layout of a log directory::

    manifest.json           the index: schema version, shapes, shards (with sha256 and episode ids), counts
    shard-00000.parquet     whole episodes, one row per frame, rows grouped by episode in the order added
    shard-00001.parquet     ...

Only shards listed in the manifest belong to the log. A shard is written to a temporary file and renamed into
place, then the manifest is rewritten the same way, so an episode is either wholly in a listed shard or absent:
a writer killed at any point loses at most the episodes it had not flushed yet, and a new writer on the same
directory resumes (``completed_episode_ids``) without duplicating any. A shard renamed into place just before a
kill is not listed; it is ignored, never overwritten, and reported by ``verify_log``.

Row schema (``SCHEMA_VERSION = 2``; version 1 lacked ``slow_compute_s`` and ``intent``), T frames, N tokens, D token features, G guidance latent, C cues:

- episode scalars, repeated on every row: ``episode_id, scene_id, scenario_type, split, policy`` (string),
  ``rollout, seed`` (int64), ``n_frames`` (int32), ``score`` (float64, 0-100), ``failed`` (bool),
  ``terminal`` (float64), ``score_components`` (JSON object string). Parquet's dictionary encoding keeps the
  repetition cheap.
- frame scalars: ``step_idx, dt`` (int32), ``action, proposed`` (int64), ``forced`` (bool),
  ``log_prob, h_norm, temperature, epsilon`` (float32); the guidance that landed at the frame: ``slow_compute_s``
  (float32, the slow planner's own compute time [s], 0 where none landed) and ``intent`` (string, "" where none).
- potentials [T+1] are stored per row as ``potential`` = Phi_t and ``potential_next`` = Phi_{t+1} (float32), the
  two terms a shaped reward needs; no per-episode side table is needed.
- features, fixed-size lists: ``tokens`` [N*D] float16 (row-major flattening of [N, D]), ``mask`` [N] bool,
  ``buffer`` [G] float16, ``cues`` [C] float16. A zero-width feature (e.g. C = 0) has no column; the manifest's
  shapes restore it.
- metric components: one float32 column ``comp/<name>`` each; every episode of a log has the same names.

The shapes {N, D, G, C} and the component names are fixed by the first episode and stored in the manifest.
One writer per directory at a time.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from .io import TMP_SUFFIX, atomic_write, atomic_write_json, sha256_file
from .records import EpisodeArrays

SCHEMA_VERSION = 2
MANIFEST = "manifest.json"
COMP_PREFIX = "comp/"

_SHARD_RE = re.compile(r"^shard-(\d+)\.parquet$")
_SHARD_PREFIX_RE = re.compile(r"^shard-(\d+)\.parquet")
_COMPRESSION = "zstd"

# (column, EpisodeArrays field, arrow type, numpy dtype) of the per-frame scalar columns.
_FRAME_COLUMNS = (
    ("dt", "dt", pa.int32(), np.int32),
    ("action", "action", pa.int64(), np.int64),
    ("proposed", "proposed", pa.int64(), np.int64),
    ("forced", "forced", pa.bool_(), np.bool_),
    ("log_prob", "log_prob", pa.float32(), np.float32),
    ("h_norm", "h_norm", pa.float32(), np.float32),
    ("temperature", "temperature", pa.float32(), np.float32),
    ("epsilon", "epsilon", pa.float32(), np.float32),
    ("slow_compute_s", "slow_compute_s", pa.float32(), np.float32),
)
# (column, EpisodeArrays field, shape keys of one row, arrow element type, numpy storage dtype).
_FEATURE_COLUMNS = (
    ("tokens", "tokens", ("N", "D"), pa.float16(), np.float16),
    ("mask", "mask", ("N",), pa.bool_(), np.bool_),
    ("buffer", "buffer", ("G",), pa.float16(), np.float16),
    ("cues", "cues", ("C",), pa.float16(), np.float16),
)
_MANIFEST_FIELDS = ("schema_version", "shapes", "component_names", "shards", "n_episodes", "n_rows")
_SHARD_FIELDS = ("file", "n_episodes", "n_rows", "sha256", "episode_ids")


class DataError(ValueError):
    """A rollout log or table is unreadable, corrupted or of another schema; the message names the file."""


def recovery_hint(log_dir: str | os.PathLike) -> str:
    """How to recover a log with a missing or damaged shard: said by every such error."""
    return (f"to recover, run `asscg verify --repair {log_dir}` (it drops the damaged shards from the manifest "
            "and sets their files aside as *.bad), then rerun the command that wrote the log: it resumes and "
            "collects only the dropped episodes again")


@dataclass
class LogReport:
    """What ``verify_log`` found in a log directory.

    Attributes:
        n_shards, n_episodes, n_rows: counts over the listed shards (all verified).
        unlisted: shard files present in the directory but not in the manifest (ignored by readers).
        orphan_tmp: temporary files left by a killed writer (ignored; removed by the next writer).
    """

    n_shards: int = 0
    n_episodes: int = 0
    n_rows: int = 0
    unlisted: list[str] = field(default_factory=list)
    orphan_tmp: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------------- manifest


def _empty_manifest(created_by: str) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "shapes": None,
        "component_names": [],
        "shards": [],
        "n_episodes": 0,
        "n_rows": 0,
        "created_by": created_by,
        "package_version": __version__,
    }


def load_manifest(log_dir: str | os.PathLike) -> dict[str, Any] | None:
    """Read and validate ``<log_dir>/manifest.json``; ``None`` when the directory holds no manifest yet.

    Raises:
        DataError: malformed JSON, a missing or mistyped field, or another schema version (names file and field).
    """
    path = Path(log_dir) / MANIFEST
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: malformed JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise DataError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    for key in _MANIFEST_FIELDS:
        if key not in manifest:
            raise DataError(f"{path}: missing field {key!r}")
    if manifest["schema_version"] != SCHEMA_VERSION:
        raise DataError(
            f"{path}: field 'schema_version' is {manifest['schema_version']!r}; this asscg {__version__} reads "
            f"schema version {SCHEMA_VERSION} only"
        )
    shapes = manifest["shapes"]
    if shapes is not None and not (
        isinstance(shapes, dict) and all(isinstance(shapes.get(k), int) and shapes[k] >= 0 for k in "NDGC")
    ):
        raise DataError(f"{path}: field 'shapes' must map N, D, G, C to non-negative ints, got {shapes!r}")
    if not isinstance(manifest["component_names"], list):
        raise DataError(f"{path}: field 'component_names' must be a list")
    if not isinstance(manifest["shards"], list):
        raise DataError(f"{path}: field 'shards' must be a list")
    for i, shard in enumerate(manifest["shards"]):
        missing = [k for k in _SHARD_FIELDS if not isinstance(shard, dict) or k not in shard]
        if missing:
            raise DataError(f"{path}: field 'shards[{i}]' lacks {', '.join(missing)}")
    return manifest


def completed_episode_ids(log_dir: str | os.PathLike) -> set[str]:
    """Ids of the episodes wholly stored in listed shards (empty for a new or missing directory)."""
    manifest = load_manifest(log_dir)
    if manifest is None:
        return set()
    return {eid for shard in manifest["shards"] for eid in shard["episode_ids"]}


# ------------------------------------------------------------------------------------------------------ writing


def _shapes_of(ep: EpisodeArrays) -> dict[str, int]:
    tokens = np.asarray(ep.tokens)
    if tokens.ndim != 3:
        raise ValueError(f"episode {ep.episode_id}: tokens must be [T, N, D], got shape {tokens.shape}")
    return {
        "N": int(tokens.shape[1]),
        "D": int(tokens.shape[2]),
        "G": int(np.asarray(ep.buffer).reshape(tokens.shape[0], -1).shape[1]),
        "C": int(np.asarray(ep.cues).reshape(tokens.shape[0], -1).shape[1]),
    }


def _check_episode(ep: EpisodeArrays, shapes: Mapping[str, int], component_names: Sequence[str]) -> None:
    """Raise ValueError naming the episode and field when ``ep`` does not fit the log's shapes."""
    T = ep.n_frames
    where = f"episode {ep.episode_id}"
    if T < 1:
        raise ValueError(f"{where}: has no frames")
    for column, attr, keys, _, _ in _FEATURE_COLUMNS:
        want = (T, *(shapes[k] for k in keys))
        got = np.shape(getattr(ep, attr))
        if got != want:
            raise ValueError(f"{where}: {attr} has shape {got}, the log expects {want} ([T, {', '.join(keys)}])")
    for _, attr, _, _ in _FRAME_COLUMNS:
        if np.shape(getattr(ep, attr)) != (T,):
            raise ValueError(f"{where}: {attr} has shape {np.shape(getattr(ep, attr))}, expected ({T},)")
    if len(ep.intent) != T:
        raise ValueError(f"{where}: intent has {len(ep.intent)} entries, expected {T}")
    if np.shape(ep.potentials) != (T + 1,):
        raise ValueError(f"{where}: potentials has shape {np.shape(ep.potentials)}, expected ({T + 1},)")
    if sorted(ep.components) != list(component_names):
        raise ValueError(
            f"{where}: components {sorted(ep.components)} differ from the log's component_names {list(component_names)}"
        )
    for name, values in ep.components.items():
        if np.shape(values) != (T,):
            raise ValueError(f"{where}: components[{name!r}] has shape {np.shape(values)}, expected ({T},)")


def _fixed_list(values: np.ndarray, width: int, elem: pa.DataType) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), type=elem), width)


def _episodes_to_table(episodes: Sequence[EpisodeArrays], shapes: Mapping[str, int], component_names) -> pa.Table:
    lengths = [ep.n_frames for ep in episodes]
    cols: dict[str, pa.Array] = {}

    def repeat(attr: str, typ: pa.DataType, value=None) -> pa.Array:
        vals = [getattr(ep, attr) if value is None else value(ep) for ep in episodes]
        return pa.array([v for v, n in zip(vals, lengths) for _ in range(n)], type=typ)

    for name in ("episode_id", "scene_id", "scenario_type", "split", "policy"):
        cols[name] = repeat(name, pa.string())
    cols["rollout"] = repeat("rollout", pa.int64())
    cols["seed"] = repeat("seed", pa.int64())
    cols["n_frames"] = pa.array(np.repeat(lengths, lengths).astype(np.int32))
    cols["score"] = repeat("score", pa.float64())
    cols["failed"] = repeat("failed", pa.bool_())
    cols["terminal"] = repeat("terminal", pa.float64())
    cols["score_components"] = repeat(
        "score_components", pa.string(), lambda ep: json.dumps({k: float(v) for k, v in ep.score_components.items()})
    )
    cols["step_idx"] = pa.array(np.concatenate([np.arange(n, dtype=np.int32) for n in lengths]))
    for column, attr, typ, dtype in _FRAME_COLUMNS:
        cols[column] = pa.array(np.concatenate([np.asarray(getattr(ep, attr), dtype=dtype) for ep in episodes]), typ)
    cols["intent"] = pa.array([i for ep in episodes for i in ep.intent], pa.string())
    pots = [np.asarray(ep.potentials, dtype=np.float32) for ep in episodes]
    cols["potential"] = pa.array(np.concatenate([p[:-1] for p in pots]))
    cols["potential_next"] = pa.array(np.concatenate([p[1:] for p in pots]))
    for column, attr, keys, elem, dtype in _FEATURE_COLUMNS:
        width = int(np.prod([shapes[k] for k in keys]))
        if width == 0:
            continue  # Arrow has no zero-size lists; the manifest's shapes restore the empty feature.
        flat = np.concatenate([np.asarray(getattr(ep, attr)).astype(dtype).reshape(-1) for ep in episodes])
        cols[column] = _fixed_list(flat, width, elem)
    for name in component_names:
        cols[COMP_PREFIX + name] = pa.array(
            np.concatenate([np.asarray(ep.components[name], dtype=np.float32) for ep in episodes])
        )
    table = pa.table(cols)
    return table.replace_schema_metadata({"asscg.schema_version": str(SCHEMA_VERSION)})


class RolloutWriter:
    """Appends episodes to a log directory, one atomically written shard per ``shard_episodes`` episodes.

    Opening an existing log continues it: the shapes and component names come from its manifest, ids already
    stored are skipped (``skip_existing=True``) or rejected with ``DataError``, and orphan temporary files from a
    killed writer are removed. Use as a context manager; leaving the block flushes the pending episodes (also on
    an exception, since every added episode is complete).

    Args:
        log_dir: the log directory (created if needed).
        shard_episodes: episodes per shard; smaller shards lose less work on a kill.
        skip_existing: skip (True) or refuse (False) an episode id that is already stored or pending.
        created_by: recorded in the manifest (e.g. the command that collected the log).
    """

    def __init__(
        self,
        log_dir: str | os.PathLike,
        shard_episodes: int = 64,
        *,
        skip_existing: bool = True,
        created_by: str = "asscg.core.data.RolloutWriter",
    ):
        if shard_episodes < 1:
            raise ValueError(f"shard_episodes must be >= 1, got {shard_episodes}")
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.shard_episodes = int(shard_episodes)
        self.skip_existing = skip_existing
        self.n_skipped = 0
        self._manifest = load_manifest(self.log_dir) or _empty_manifest(created_by)
        self._ids = {eid for shard in self._manifest["shards"] for eid in shard["episode_ids"]}
        self._pending: list[EpisodeArrays] = []
        for tmp in _orphan_tmp_files(self.log_dir):
            tmp.unlink(missing_ok=True)
        # Never reuse a name on disk: an unlisted shard from a killed writer stays untouched for verify_log.
        # (also not the name of a shard set aside as *.bad by repair_log)
        indices = [int(m.group(1)) for p in self.log_dir.iterdir() if (m := _SHARD_PREFIX_RE.match(p.name))]
        indices += [int(m.group(1)) for s in self._manifest["shards"] if (m := _SHARD_RE.match(s["file"]))]
        self._next_index = max(indices, default=-1) + 1

    @property
    def episode_ids(self) -> set[str]:
        """Ids stored in listed shards or pending in this writer."""
        return set(self._ids)

    def add(self, ep: EpisodeArrays) -> bool:
        """Queue one episode; writes a shard when ``shard_episodes`` are pending.

        Returns:
            True if queued, False if skipped because its id is already stored or pending.
        """
        if ep.episode_id in self._ids:
            if self.skip_existing:
                self.n_skipped += 1
                return False
            raise DataError(f"{self.log_dir / MANIFEST}: episode {ep.episode_id!r} is already in the log")
        if self._manifest["shapes"] is None:
            self._manifest["shapes"] = _shapes_of(ep)
            self._manifest["component_names"] = sorted(ep.components)
        _check_episode(ep, self._manifest["shapes"], self._manifest["component_names"])
        self._pending.append(ep)
        self._ids.add(ep.episode_id)
        if len(self._pending) >= self.shard_episodes:
            self.flush()
        return True

    def flush(self) -> None:
        """Write the pending episodes as one shard, then the manifest (both atomically). No-op when none pend."""
        if not self._pending:
            return
        episodes, name = self._pending, f"shard-{self._next_index:05d}.parquet"
        table = _episodes_to_table(episodes, self._manifest["shapes"], self._manifest["component_names"])
        path = atomic_write(self.log_dir / name, lambda tmp: pq.write_table(table, tmp, compression=_COMPRESSION))
        self._manifest["shards"].append(
            {
                "file": name,
                "n_episodes": len(episodes),
                "n_rows": table.num_rows,
                "sha256": sha256_file(path),
                "episode_ids": [ep.episode_id for ep in episodes],
            }
        )
        self._manifest["n_episodes"] += len(episodes)
        self._manifest["n_rows"] += table.num_rows
        self._manifest["package_version"] = __version__
        atomic_write_json(self.log_dir / MANIFEST, self._manifest)
        self._pending = []
        self._next_index += 1

    def close(self) -> None:
        """Flush the pending episodes."""
        self.flush()

    def __enter__(self) -> "RolloutWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.flush()
            return
        try:
            self.flush()
        except Exception:  # keep the original exception; the unflushed episodes are simply re-collected
            pass


# ------------------------------------------------------------------------------------------------------ reading


def _orphan_tmp_files(log_dir: Path) -> list[Path]:
    return sorted(p for p in log_dir.iterdir() if p.name.startswith(".") and p.name.endswith(TMP_SUFFIX))


def _require_manifest(log_dir: Path) -> dict[str, Any]:
    manifest = load_manifest(log_dir)
    if manifest is None:
        raise FileNotFoundError(f"{log_dir / MANIFEST}: no rollout log manifest (not a log directory, or empty)")
    return manifest


def _read_shard(path: Path, shard: Mapping[str, Any], verify: bool, hint: bool = True) -> pa.Table:
    """A listed shard's table; ``hint``: the error ends with how to recover (``recovery_hint``)."""
    tail = f"; {recovery_hint(path.parent)}" if hint else ""
    if not path.exists():
        raise DataError(f"{path}: shard listed in the manifest is missing{tail}")
    if verify:
        digest = sha256_file(path)
        if digest != shard["sha256"]:
            raise DataError(f"{path}: checksum mismatch (sha256 {digest[:12]}..., manifest "
                            f"{shard['sha256'][:12]}...){tail}")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types (ArrowInvalid, OSError) for damaged files
        raise DataError(f"{path}: unreadable Parquet shard ({type(exc).__name__}: {exc}){tail}") from None
    if table.num_rows != shard["n_rows"]:
        raise DataError(f"{path}: {table.num_rows} rows, the manifest lists {shard['n_rows']}{tail}")
    return table


def _column(table: pa.Table, name: str, path: Path) -> np.ndarray:
    if name not in table.column_names:
        raise DataError(f"{path}: missing column {name!r}")
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        return col.values.to_numpy(zero_copy_only=False)
    return col.to_numpy(zero_copy_only=False)


def _table_to_episodes(table: pa.Table, manifest: Mapping[str, Any], path: Path) -> list[EpisodeArrays]:
    shapes, names = manifest["shapes"], manifest["component_names"]
    ids = _column(table, "episode_id", path)
    # Rows of one episode are contiguous, in the order written.
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ends = np.r_[starts[1:], len(ids)]
    col = {name: _column(table, name, path) for name in table.column_names if not name.startswith(COMP_PREFIX)}
    comps = {name: _column(table, COMP_PREFIX + name, path) for name in names}
    n_rows = len(ids)
    feats = {}
    for column, attr, keys, _, dtype in _FEATURE_COLUMNS:
        shape = (n_rows, *(shapes[k] for k in keys))
        flat = col[column] if column in col else np.zeros(0, dtype)
        feats[attr] = flat.reshape(shape)
    episodes = []
    for s, e in zip(starts.tolist(), ends.tolist()):
        if col["n_frames"][s] != e - s or not np.array_equal(col["step_idx"][s:e], np.arange(e - s)):
            raise DataError(f"{path}: episode {ids[s]!r} has inconsistent rows (n_frames/step_idx)")
        episodes.append(
            EpisodeArrays(
                episode_id=str(ids[s]),
                scene_id=str(col["scene_id"][s]),
                scenario_type=str(col["scenario_type"][s]),
                split=str(col["split"][s]),
                policy=str(col["policy"][s]),
                rollout=int(col["rollout"][s]),
                seed=int(col["seed"][s]),
                score=float(col["score"][s]),
                failed=bool(col["failed"][s]),
                tokens=feats["tokens"][s:e].astype(np.float32),
                mask=feats["mask"][s:e].astype(bool),
                buffer=feats["buffer"][s:e].astype(np.float32),
                cues=feats["cues"][s:e].astype(np.float32),
                **{attr: col[column][s:e].astype(dtype) for column, attr, _, dtype in _FRAME_COLUMNS},
                components={name: comps[name][s:e].astype(np.float32) for name in names},
                potentials=np.r_[col["potential"][s:e], col["potential_next"][e - 1 : e]].astype(np.float32),
                terminal=float(col["terminal"][s]),
                score_components=json.loads(col["score_components"][s]),
                intent=tuple(str(i) for i in col["intent"][s:e]),
            )
        )
    return episodes


def iter_episodes(log_dir: str | os.PathLike, verify: bool = True) -> Iterator[EpisodeArrays]:
    """Yield the log's episodes shard by shard (manifest order, then the order added); features as float32.

    Args:
        verify: check each shard's sha256 against the manifest before decoding it.

    Raises:
        FileNotFoundError: no manifest in ``log_dir``.
        DataError: a listed shard is missing, fails its checksum, cannot be decoded or disagrees with the manifest.
    """
    log_dir = Path(log_dir)
    manifest = _require_manifest(log_dir)
    for shard in manifest["shards"]:
        path = log_dir / shard["file"]
        episodes = _table_to_episodes(_read_shard(path, shard, verify), manifest, path)
        if [ep.episode_id for ep in episodes] != list(shard["episode_ids"]):
            raise DataError(f"{path}: episode ids differ from the manifest's list; {recovery_hint(log_dir)}")
        yield from episodes


def episode_digest(ep: EpisodeArrays, skip: Sequence[str] = ("slow_compute_s",)) -> str:
    """SHA-256 of everything an episode stores (scalars and arrays as read back) but the fields in ``skip``
    (default: the slow planner's measured compute time [s], a wall-clock field): equal digests, equal rows.
    Compares the episodes of two logs whatever their shard layout (``bench/faults.py``, resume tests)."""
    import dataclasses
    import hashlib

    h = hashlib.sha256()
    for f in dataclasses.fields(ep):
        if f.name in skip:
            continue
        value = getattr(ep, f.name)
        if isinstance(value, Mapping):
            value = {k: value[k] for k in sorted(value)}
            items = [(k, np.asarray(v)) for k, v in value.items()]
        else:
            items = [("", np.asarray(value) if isinstance(value, np.ndarray) else value)]
        for k, v in items:
            h.update(f"{f.name}/{k}:".encode())
            h.update(v.tobytes() + str(v.dtype).encode() + str(v.shape).encode() if isinstance(v, np.ndarray)
                     else repr(v).encode())
    return h.hexdigest()


def read_episodes(log_dir: str | os.PathLike, verify: bool = True) -> list[EpisodeArrays]:
    """All episodes of a log, in a stable order; see ``iter_episodes``."""
    return list(iter_episodes(log_dir, verify=verify))


def verify_log(log_dir: str | os.PathLike) -> LogReport:
    """Check every listed shard's checksum, readability and counts; report unlisted shards and orphan temp files.

    Raises:
        DataError: listing every bad shard by file name and reason (checksum mismatch, unreadable, missing, ...).
    """
    log_dir = Path(log_dir)
    manifest = _require_manifest(log_dir)
    problems = [str(exc) for _, exc in _bad_shards(log_dir, manifest)]
    if problems:
        raise DataError(f"{len(problems)} bad shard(s) in {log_dir}:\n" + "\n".join(problems)
                        + f"\n{recovery_hint(log_dir)}")
    listed = {shard["file"] for shard in manifest["shards"]}
    return LogReport(
        n_shards=len(manifest["shards"]),
        n_episodes=sum(s["n_episodes"] for s in manifest["shards"]),
        n_rows=sum(s["n_rows"] for s in manifest["shards"]),
        unlisted=sorted(p.name for p in log_dir.iterdir() if _SHARD_RE.match(p.name) and p.name not in listed),
        orphan_tmp=[p.name for p in _orphan_tmp_files(log_dir)],
    )


def _bad_shards(log_dir: Path, manifest: Mapping[str, Any]) -> list[tuple[dict, DataError]]:
    """(shard entry, error) for every listed shard that is missing, damaged or disagrees with the manifest."""
    bad = []
    for shard in manifest["shards"]:
        path = log_dir / shard["file"]
        try:
            table = _read_shard(path, shard, verify=True, hint=False)
            ids = [ep.episode_id for ep in _table_to_episodes(table, manifest, path)]
            if ids != list(shard["episode_ids"]):
                raise DataError(f"{path}: episode ids differ from the manifest's list")
        except DataError as exc:
            bad.append((shard, exc))
    return bad


def repair_log(log_dir: str | os.PathLike) -> list[str]:
    """Drop every bad listed shard (missing, failing its checksum, unreadable) from the manifest, so that the
    command that wrote the log collects its episodes again on its next run (resume); the good shards stay as
    they are. A bad shard's file is renamed to ``<file>.bad`` (kept for inspection, never read). The manifest is
    rewritten atomically.

    Returns:
        messages naming each dropped shard, its episode count and why (empty: nothing to repair).

    Raises:
        FileNotFoundError: no manifest in ``log_dir``.
        DataError: the manifest itself is unreadable (delete the log directory and rerun, nothing can be kept).
    """
    log_dir = Path(log_dir)
    manifest = _require_manifest(log_dir)
    bad = _bad_shards(log_dir, manifest)
    if not bad:
        return []
    dropped = {id(shard) for shard, _ in bad}
    manifest = dict(manifest)
    manifest["shards"] = [s for s in manifest["shards"] if id(s) not in dropped]
    manifest["n_episodes"] = sum(s["n_episodes"] for s in manifest["shards"])
    manifest["n_rows"] = sum(s["n_rows"] for s in manifest["shards"])
    atomic_write_json(log_dir / MANIFEST, manifest)
    messages = []
    for shard, exc in bad:
        path = log_dir / shard["file"]
        if path.exists():
            os.replace(path, path.with_name(path.name + ".bad"))
        messages.append(f"dropped {shard['file']} ({shard['n_episodes']} episodes): {exc}")
    return messages


# ------------------------------------------------------------------------------------------------ plain tables


def write_table(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write ``rows`` (dicts with the same keys; scalars, strings or lists) as one Parquet file, atomically."""
    table = pa.Table.from_pylist([dict(r) for r in rows])
    return atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression=_COMPRESSION))


def read_table(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a Parquet file written by ``write_table`` back as a list of dicts.

    Raises:
        FileNotFoundError: no such file.
        DataError: the file is not readable Parquet (names the file).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such table")
    try:
        return pq.read_table(path).to_pylist()
    except Exception as exc:
        raise DataError(f"{path}: unreadable Parquet table ({type(exc).__name__}: {exc})") from None
