"""Stage records: a folder's stage is reused only for the configuration that made it, also across new options."""

import json

import pytest

from asscg.core.stages import StageBook, StageMismatch

DEFAULTS = {"sft": {"lr": 0.001, "epochs": 30, "new_flag": False}, "benchmark": {"name": "x", "options": {}}}


def _book(tmp_path, sft, **kw):
    return StageBook(tmp_path, {"sft": sft, "benchmark": {"name": "x", "options": {"n": 4}}}, **kw)


def _write_old_record(tmp_path):
    """A record written before ``sft.new_flag`` existed."""
    (tmp_path / "stages.json").write_text(json.dumps({"sft_seed0": {"sft": {"lr": 0.001, "epochs": 30},
                                                                    "benchmark": {"name": "x", "options": {"n": 4}}}}))
    (tmp_path / "gate.bin").write_bytes(b"weights")


def test_a_record_that_predates_an_option_matches_its_default(tmp_path):
    _write_old_record(tmp_path)
    book = _book(tmp_path, {"lr": 0.001, "epochs": 30, "new_flag": False}, defaults=DEFAULTS)
    book.claim("sft_seed0", ("sft", "benchmark"), [tmp_path / "gate.bin"])
    book.check("sft_seed0", ("sft", "benchmark"))
    assert (tmp_path / "gate.bin").exists()


def test_a_record_that_predates_an_option_refuses_another_value(tmp_path):
    _write_old_record(tmp_path)
    book = _book(tmp_path, {"lr": 0.001, "epochs": 30, "new_flag": True}, defaults=DEFAULTS)
    with pytest.raises(StageMismatch, match=r"sft\.new_flag: False -> True"):
        book.claim("sft_seed0", ("sft", "benchmark"), [tmp_path / "gate.bin"])
    with pytest.raises(StageMismatch, match=r"sft\.new_flag: False -> True"):
        book.check("sft_seed0", ("sft", "benchmark"))
    # without defaults an absent setting is a difference, whatever its value
    plain = _book(tmp_path, {"lr": 0.001, "epochs": 30, "new_flag": False})
    with pytest.raises(StageMismatch, match=r"sft\.new_flag: \(absent\) -> False"):
        plain.claim("sft_seed0", ("sft",), [tmp_path / "gate.bin"])


def test_force_replaces_a_mismatched_stage(tmp_path):
    _write_old_record(tmp_path)
    book = _book(tmp_path, {"lr": 0.01, "epochs": 30, "new_flag": False}, force=True, defaults=DEFAULTS)
    book.claim("sft_seed0", ("sft", "benchmark"), [tmp_path / "gate.bin"])
    assert not (tmp_path / "gate.bin").exists()
    assert json.loads((tmp_path / "stages.json").read_text())["sft_seed0"]["sft"]["lr"] == 0.01
