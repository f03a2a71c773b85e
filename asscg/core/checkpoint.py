"""Model checkpoints: safetensors weights plus JSON metadata, checked for compatibility before loading.

A checkpoint ``<stem>`` is two files:

- ``<stem>.safetensors``: the module's ``state_dict`` (safetensors never unpickles code);
- ``<stem>.json``: the caller's ``meta`` (config, action space, feature sizes, backbone, ...) plus
  ``format_version``, ``package_version``, ``tensors`` ({name: {"shape", "dtype"}}) and ``safetensors_sha256``.

Both are written atomically, weights first; the JSON names the weights' sha256, so a kill between the two writes
(or a stray copy) is detected on load instead of pairing new weights with old metadata.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from .. import __version__
from .io import atomic_write, atomic_write_json, sha256_file

FORMAT_VERSION = 1
_RESERVED = ("format_version", "package_version", "tensors", "safetensors_sha256")


class CheckpointError(ValueError):
    """A checkpoint is unreadable or its two files disagree; the message names the file."""


class CheckpointMismatch(CheckpointError):
    """A checkpoint does not fit the model it is loaded into; the message lists every mismatched field."""


def _paths(path_stem: str | os.PathLike) -> tuple[Path, Path]:
    stem = Path(path_stem)
    if stem.suffix in (".safetensors", ".json"):
        stem = stem.with_suffix("")
    return stem.with_name(stem.name + ".safetensors"), stem.with_name(stem.name + ".json")


def _jsonable(value: Any) -> Any:
    # Compare values the way they come back from JSON (tuples become lists, ...).
    return json.loads(json.dumps(value))


def save_checkpoint(path_stem: str | os.PathLike, model: nn.Module, meta: Mapping[str, Any]) -> Path:
    """Save ``model.state_dict()`` to ``<stem>.safetensors`` and ``meta`` (+ format info) to ``<stem>.json``.

    Args:
        path_stem: path without suffix; parent directories are created.
        model: the module to save (tensors are copied to CPU).
        meta: JSON-serialisable metadata; the keys compared on load (action_space, token_dim, guidance_dim,
            cue_dim, n_actions, backbone, d_model, n_layers, ...) belong here.

    Returns:
        the JSON path.
    """
    weights_path, meta_path = _paths(path_stem)
    clash = [k for k in _RESERVED if k in meta]
    if clash:
        raise ValueError(f"checkpoint meta must not set the reserved keys {clash}")
    try:
        meta = _jsonable(dict(meta))
    except TypeError as exc:
        raise TypeError(f"checkpoint meta for {meta_path} is not JSON-serialisable: {exc}") from None
    # Clone: safetensors refuses tensors that share storage (tied weights) and non-contiguous views.
    state = {k: v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    atomic_write(weights_path, lambda tmp: save_file(state, tmp, metadata={"format": "pt"}))
    meta.update(
        format_version=FORMAT_VERSION,
        package_version=__version__,
        tensors={k: {"shape": list(v.shape), "dtype": str(v.dtype).removeprefix("torch.")} for k, v in state.items()},
        safetensors_sha256=sha256_file(weights_path),
    )
    return atomic_write_json(meta_path, meta)


def _read_verified_tensors(weights_path: Path, meta_path: Path, meta: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """The tensors of ``weights_path`` once its sha256 matches the one its metadata recorded."""
    if not weights_path.exists():
        raise FileNotFoundError(f"{weights_path}: no checkpoint weights file")
    if sha256_file(weights_path) != meta.get("safetensors_sha256"):
        raise CheckpointError(
            f"{weights_path}: sha256 differs from {meta_path.name} (written by another save, or corrupted)"
        )
    try:
        return load_file(weights_path, device="cpu")
    except Exception as exc:  # safetensors raises its own SafetensorError for damaged files
        raise CheckpointError(f"{weights_path}: unreadable safetensors file ({type(exc).__name__}: {exc})") from None


def read_checkpoint_meta(path_stem: str | os.PathLike) -> dict[str, Any]:
    """The stored metadata of a checkpoint (e.g. to build a matching model before ``load_checkpoint``).

    Raises:
        FileNotFoundError: ``<stem>.json`` does not exist.
        CheckpointError: malformed JSON or another ``format_version``.
    """
    _, meta_path = _paths(path_stem)
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path}: no checkpoint metadata file")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{meta_path}: malformed JSON ({exc})") from None
    if not isinstance(meta, dict) or "tensors" not in meta:
        raise CheckpointError(f"{meta_path}: not checkpoint metadata (no 'tensors' field)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{meta_path}: field 'format_version' is {meta.get('format_version')!r}; this asscg {__version__} "
            f"reads format version {FORMAT_VERSION}"
        )
    return meta


def load_checkpoint(
    path_stem: str | os.PathLike, model: nn.Module, expected: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """Load a checkpoint into ``model`` after checking that it fits; returns the stored metadata.

    Args:
        path_stem: as given to ``save_checkpoint``.
        model: the module to fill (``strict`` loading: same tensor names and shapes).
        expected: metadata the model was built with; every key is compared with the checkpoint's value.

    Raises:
        FileNotFoundError: a checkpoint file is missing (names the path).
        CheckpointMismatch: ``field: checkpoint=X, model=Y`` for each differing ``expected`` key, or the tensor
            names missing / unexpected / of another shape.
        CheckpointError: the weights file does not match its metadata (sha256) or cannot be read.
    """
    weights_path, meta_path = _paths(path_stem)
    meta = read_checkpoint_meta(path_stem)
    mismatched = []
    for key, want in (expected or {}).items():
        have = meta.get(key, "<absent>")
        if have != _jsonable(want):
            mismatched.append(f"{key}: checkpoint={have!r}, model={want!r}")
    if mismatched:
        raise CheckpointMismatch(f"{meta_path} does not fit the model:\n  " + "\n  ".join(mismatched))

    state = _read_verified_tensors(weights_path, meta_path, meta)

    own = model.state_dict()
    problems = [f"missing in checkpoint: {k}" for k in own if k not in state]
    problems += [f"unexpected in checkpoint: {k}" for k in state if k not in own]
    problems += [
        f"{k}: checkpoint shape={list(state[k].shape)}, model shape={list(v.shape)}"
        for k, v in own.items()
        if k in state and state[k].shape != v.shape
    ]
    if problems:
        raise CheckpointMismatch(f"{weights_path} does not fit the model:\n  " + "\n  ".join(problems))
    try:
        with torch.no_grad():
            model.load_state_dict(state, strict=True)
    except RuntimeError as exc:  # e.g. a dtype the parameter cannot take
        raise CheckpointMismatch(f"{weights_path} does not fit the model: {exc}") from None
    return meta


def save_optimizer(path_stem: str | os.PathLike, optimizer: torch.optim.Optimizer,
                   meta: Mapping[str, Any] | None = None) -> Path:
    """Save an optimiser's state (e.g. AdamW's step counts and moments) next to a model checkpoint.

    Same two-file layout as ``save_checkpoint``: the per-parameter tensors go to ``<stem>.safetensors`` (keys
    ``<param index>/<name>``), the parameter groups (hyper-parameters), non-tensor state and ``meta`` to
    ``<stem>.json``, with the weights' sha256. Resuming with it continues the optimisation exactly instead of
    restarting the moments from zero.
    """
    weights_path, meta_path = _paths(path_stem)
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, Any] = {}
    for i, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{i}/{k}"] = v.detach().to("cpu").contiguous().clone()
            else:
                scalars[f"{i}/{k}"] = v
    atomic_write(weights_path, lambda tmp: save_file(tensors, tmp, metadata={"format": "pt"}))
    info = _jsonable({**dict(meta or {}), "optimizer": type(optimizer).__name__, "param_groups": sd["param_groups"],
                      "scalar_state": scalars})
    info.update(format_version=FORMAT_VERSION, package_version=__version__,
                tensors={k: {"shape": list(v.shape), "dtype": str(v.dtype).removeprefix("torch.")}
                         for k, v in tensors.items()},
                safetensors_sha256=sha256_file(weights_path))
    return atomic_write_json(meta_path, info)


def load_optimizer(path_stem: str | os.PathLike, optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Load ``save_optimizer``'s files into ``optimizer`` (built over the same parameters); returns the meta.

    Raises:
        FileNotFoundError / CheckpointError: as ``load_checkpoint``.
        CheckpointMismatch: another optimiser class, other parameter groups, or a state tensor whose shape is not
            its parameter's (names the file and the parameter index).
    """
    weights_path, meta_path = _paths(path_stem)
    meta = read_checkpoint_meta(path_stem)
    if meta.get("optimizer") != type(optimizer).__name__:
        raise CheckpointMismatch(f"{meta_path}: optimizer={meta.get('optimizer')!r}, "
                                 f"this one is {type(optimizer).__name__}")
    tensors = _read_verified_tensors(weights_path, meta_path, meta)
    groups = meta["param_groups"]
    own = optimizer.state_dict()["param_groups"]
    if [len(g["params"]) for g in groups] != [len(g["params"]) for g in own]:
        raise CheckpointMismatch(f"{meta_path}: parameter groups of sizes {[len(g['params']) for g in groups]}, "
                                 f"this optimizer has {[len(g['params']) for g in own]}")
    params = [p for g in optimizer.param_groups for p in g["params"]]
    state: dict[int, dict[str, Any]] = {}
    for key, v in tensors.items():
        i, name = key.split("/", 1)
        if v.ndim > 0 and v.shape != params[int(i)].shape:  # moments / momentum buffers are shaped like their param
            raise CheckpointMismatch(f"{weights_path}: state {key} has shape {list(v.shape)}, parameter {i} has "
                                     f"{list(params[int(i)].shape)}")
        state.setdefault(int(i), {})[name] = v
    for key, v in meta.get("scalar_state", {}).items():
        i, name = key.split("/", 1)
        state.setdefault(int(i), {})[name] = v
    for g in groups:
        if "betas" in g:
            g["betas"] = tuple(g["betas"])
    optimizer.load_state_dict({"state": state, "param_groups": groups})
    return meta
