"""Faults a collection survives: SIGKILL at random points, a killed Ray worker, a damaged log, a full disk.

Each resumed or recovered log must hold exactly the episodes of an uninterrupted run: the same ids, none lost
or duplicated, and equal rows (``episode_digest``). ``bench/faults.py`` runs the same drills and prints a table.
"""

import importlib.util
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from asscg.cli import run
from asscg.core.data import MANIFEST, episode_digest, read_episodes, verify_log

ROOT = Path(__file__).resolve().parents[1]
# 36 episodes in shards of 2: each of the three kills comes at most 3 shards (6 episodes) and 50 ms after the last,
# so all three land before the end
ARGS = ["benchmark.options={n_train: 12, n_val: 2, n_test: 2, n_frames: 60}", "collect.strides=[1,5]",
        "collect.chunk=2"]


def collect_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "asscg.cli", "collect", "--benchmark", "synthetic", "--out", str(out), *ARGS,
            *extra]


def digests(log_dir: Path) -> dict[str, str]:
    """episode id -> digest of its rows; fails on a duplicated id."""
    eps = read_episodes(log_dir)
    ids = [e.episode_id for e in eps]
    assert len(ids) == len(set(ids)), "duplicated episodes"
    return {e.episode_id: episode_digest(e) for e in eps}


def n_logged(log_dir: Path) -> int:
    try:
        return json.loads((log_dir / MANIFEST).read_text())["n_episodes"]
    except (OSError, ValueError, KeyError):
        return 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, str]:
    """The uninterrupted collection (local executor, 1 worker)."""
    out = tmp_path_factory.mktemp("ref")
    assert subprocess.run(collect_cmd(out, "executor=local", "workers=1"), cwd=ROOT).returncode == 0
    return digests(out / "logs" / "schedules")


def test_collect_killed_three_times_then_resumed_is_exact(tmp_path, reference):
    rng = random.Random(18)
    log_dir = tmp_path / "logs" / "schedules"
    for _ in range(3):
        before = n_logged(log_dir)
        proc = subprocess.Popen(collect_cmd(tmp_path, "executor=local", "workers=1"), cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        target = before + 2 * rng.randint(1, 3)  # a random point: 1-3 more shards, then up to 50 ms later
        deadline = time.time() + 300
        while n_logged(log_dir) < target and proc.poll() is None and time.time() < deadline:
            time.sleep(0.01)
        # short: on a fast machine half a second covers many cheap shards and the run could reach its end
        time.sleep(rng.uniform(0.0, 0.05))
        proc.send_signal(signal.SIGKILL)
        assert proc.wait() == -signal.SIGKILL, "the collection finished before it could be killed"
        verify_log(log_dir)  # what a killed writer left is a valid log
        assert n_logged(log_dir) < len(reference)
    assert subprocess.run(collect_cmd(tmp_path, "executor=local", "workers=1"), cwd=ROOT).returncode == 0
    assert digests(log_dir) == reference


@pytest.mark.slow  # Ray's start-up alone is about 15 s on 2 shared cores; test_cli checks Ray rows == local rows
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray extra not installed")
def test_killed_ray_worker_gives_the_local_rows(tmp_path, reference):
    """A Ray worker SIGKILLed while it runs an episode: Ray retries the task, the rows equal the local run's."""

    proc = subprocess.Popen(collect_cmd(tmp_path, "executor=ray", "workers=2"), cwd=ROOT)
    killed = None
    try:
        deadline = time.time() + 300
        while killed is None and proc.poll() is None and time.time() < deadline:
            ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
            busy = [int(line.split()[0]) for line in ps.splitlines() if "ray::_ray_job" in line]
            if busy and n_logged(tmp_path / "logs" / "schedules") >= 2:
                killed = busy[0]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        assert proc.wait(timeout=600) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "no Ray worker was seen running an episode"
    assert digests(tmp_path / "logs" / "schedules") == reference


@pytest.mark.parametrize("damage", ["delete", "truncate"])
def test_damaged_log_error_says_how_to_recover(tmp_path, capsys, reference, damage):
    out = tmp_path / "r"
    assert run(["collect", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *ARGS]) == 0
    log_dir = out / "logs" / "schedules"
    victim = sorted(log_dir.glob("shard-*.parquet"))[1]
    if damage == "delete":
        victim.unlink()
    else:
        victim.write_bytes(victim.read_bytes()[:100])
    capsys.readouterr()
    assert run(["train-sft", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *ARGS]) != 0
    err = capsys.readouterr().err
    assert victim.name in err and f"asscg verify --repair {log_dir}" in err and "rerun the command" in err
    assert run(["verify", str(out)]) == 1
    assert victim.name in capsys.readouterr().err
    assert run(["verify", "--repair", str(out)]) == 0
    assert f"dropped {victim.name} (2 episodes)" in capsys.readouterr().out
    assert run(["collect", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *ARGS]) == 0
    assert run(["verify", str(log_dir)]) == 0
    assert digests(log_dir) == reference


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (root only; skipped where mounting is not permitted), unmounted afterwards."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)])


def test_full_disk_fails_naming_the_file_and_keeps_what_was_written(small_disk, capsys, reference):
    filler = small_disk / "filler"
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    filler.write_bytes(b"\0" * (free - 160 * 1024))  # room for a few shards only
    out = small_disk / "run"
    capsys.readouterr()
    assert run(["collect", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *ARGS]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "disk is full" in err and str(out / "logs" / "schedules") in err
    log_dir = out / "logs" / "schedules"
    report = verify_log(log_dir)  # the shards written before the disk filled up are complete
    assert 0 < report.n_episodes < len(reference) and not report.orphan_tmp
    got = digests(log_dir)
    assert all(reference[k] == v for k, v in got.items())
    filler.unlink()  # space again: the rerun resumes to exactly the uninterrupted log
    assert run(["collect", "--benchmark", "synthetic", "--out", str(out), "executor=serial", *ARGS]) == 0
    assert digests(log_dir) == reference
