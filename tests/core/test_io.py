"""Atomic writes: whole files only, normal permissions, nothing left behind on failure."""

import os
import stat

import numpy as np
import pytest

from asscg.core.io import TMP_SUFFIX, atomic_write, atomic_write_npz, atomic_write_text


def test_written_files_get_the_mode_of_a_plain_open(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644  # not mkstemp's 0600


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = atomic_write_text(tmp_path / "a.txt", "old")

    def broken(tmp: str) -> None:
        with open(tmp, "w") as fh:
            fh.write("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, broken)
    assert path.read_text() == "old"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(TMP_SUFFIX)]


def test_npz_lands_under_its_own_name(tmp_path):
    path = atomic_write_npz(tmp_path / "d.npz", {"x": np.arange(3)})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]
    with np.load(path) as z:
        assert z["x"].tolist() == [0, 1, 2]
