"""Checkpoints: exact round trip, no pickle, and every mismatch named."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from asscg import __version__
from asscg.core.checkpoint import (
    CheckpointError,
    CheckpointMismatch,
    load_checkpoint,
    read_checkpoint_meta,
    save_checkpoint,
)


class TinyGate(nn.Module):
    def __init__(self, token_dim=6, d_model=8, n_actions=3):
        super().__init__()
        self.pool = nn.Linear(token_dim, d_model)
        self.norm = nn.LayerNorm(d_model)
        self.head = nn.Linear(d_model, n_actions)
        self.register_buffer("steps", torch.tensor(7, dtype=torch.int64))


def meta_of(action_space="qcd", token_dim=6, d_model=8, n_actions=3):
    return {
        "action_space": action_space,
        "token_dim": token_dim,
        "n_actions": n_actions,
        "d_model": d_model,
        "backbone": "mlp",
        "config": {"lr": 3e-4, "layers": [8, 8]},
    }


def saved(tmp_path, **kw):
    torch.manual_seed(0)
    model = TinyGate(**{k: v for k, v in kw.items() if k != "action_space"})
    save_checkpoint(tmp_path / "ckpt" / "gate", model, meta_of(**kw))
    return model, tmp_path / "ckpt" / "gate"


def test_round_trip_exact(tmp_path):
    model, stem = saved(tmp_path)
    other = TinyGate()
    meta = load_checkpoint(stem, other, expected=meta_of())
    for (k, a), (_, b) in zip(model.state_dict().items(), other.state_dict().items()):
        assert torch.equal(a, b), k
    assert meta["package_version"] == __version__ and meta["format_version"] == 1
    assert meta["config"] == {"lr": 3e-4, "layers": [8, 8]}
    assert meta["tensors"]["head.weight"] == {"shape": [3, 8], "dtype": "float32"}
    assert read_checkpoint_meta(str(stem) + ".json")["backbone"] == "mlp"
    assert sorted(p.name for p in stem.parent.iterdir()) == ["gate.json", "gate.safetensors"]


def test_never_unpickles(tmp_path, monkeypatch):
    _, stem = saved(tmp_path)

    def refuse(*a, **k):
        raise AssertionError("pickle-based loading used")

    monkeypatch.setattr(torch, "load", refuse)
    monkeypatch.setattr("pickle.load", refuse)
    monkeypatch.setattr("pickle.loads", refuse)
    load_checkpoint(stem, TinyGate())


def test_other_action_space_and_sizes_named(tmp_path):
    _, stem = saved(tmp_path, action_space="binary", n_actions=2)
    with pytest.raises(CheckpointMismatch) as info:
        load_checkpoint(stem, TinyGate(), expected=meta_of())
    msg = str(info.value)
    assert "gate.json" in msg
    assert "action_space: checkpoint='binary', model='qcd'" in msg
    assert "n_actions: checkpoint=2, model=3" in msg
    assert "d_model" not in msg  # only the fields that differ


def test_field_absent_from_checkpoint(tmp_path):
    _, stem = saved(tmp_path)
    with pytest.raises(CheckpointMismatch, match="cue_dim: checkpoint='<absent>', model=4"):
        load_checkpoint(stem, TinyGate(), expected={**meta_of(), "cue_dim": 4})


def test_tensor_shape_and_names_mismatch_without_expected(tmp_path):
    _, stem = saved(tmp_path, d_model=8)
    with pytest.raises(CheckpointMismatch) as info:
        load_checkpoint(stem, TinyGate(d_model=16))
    assert "pool.weight: checkpoint shape=[8, 6], model shape=[16, 6]" in str(info.value)

    bigger = TinyGate()
    bigger.extra = nn.Linear(2, 2)
    with pytest.raises(CheckpointMismatch, match="missing in checkpoint: extra.weight"):
        load_checkpoint(stem, bigger)


def test_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nothing\.json"):
        load_checkpoint(tmp_path / "nothing", TinyGate())
    _, stem = saved(tmp_path)
    stem.with_suffix(".safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"gate\.safetensors"):
        load_checkpoint(stem, TinyGate())


def test_weights_from_another_save_detected(tmp_path):
    _, stem = saved(tmp_path)
    weights = stem.with_suffix(".safetensors")
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"gate\.safetensors: sha256 differs"):
        load_checkpoint(stem, TinyGate())


def test_bad_meta(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(tmp_path / "g", TinyGate(), {"tensors": 1})
    with pytest.raises(TypeError, match="JSON"):
        save_checkpoint(tmp_path / "g", TinyGate(), {"x": object()})
    _, stem = saved(tmp_path)
    meta_path = stem.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta_path.write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(CheckpointError, match="format_version"):
        load_checkpoint(stem, TinyGate())
