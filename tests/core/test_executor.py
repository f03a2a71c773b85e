"""Executors: same ordered results everywhere, worker errors name the item, unknown names are refused."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from asscg.core.executor import (
    Executor,
    LocalExecutor,
    SerialExecutor,
    WorkerError,
    make_executor,
)

ITEMS = list(range(12))


def seeded_job(item: int) -> dict:
    """A small deterministic "episode": numpy and torch draws seeded from the item only."""
    rng = np.random.default_rng(item)
    gen = torch.Generator().manual_seed(item)
    x = torch.randn(16, 8, generator=gen) @ torch.from_numpy(rng.normal(size=(8, 4)).astype(np.float32))
    return {"item": item, "score": float(x.tanh().sum()), "actions": rng.integers(0, 3, 5).tolist()}


def torch_threads(_item) -> int:
    return torch.get_num_threads()


class Unpicklable(Exception):
    def __init__(self, handle):
        super().__init__("bad handle")
        self.handle = handle

    def __reduce__(self):
        raise TypeError("cannot pickle")


def failing_job(item: int) -> int:
    if item == 3:
        raise ValueError(f"bad item {item}")
    if item == 5:
        raise Unpicklable(lambda: None)
    return item


@pytest.fixture(scope="module")
def local():
    with LocalExecutor(workers=2) as ex:
        yield ex


def test_serial_and_local_identical_in_order(local):
    want = [seeded_job(i) for i in ITEMS]
    assert SerialExecutor().map(seeded_job, ITEMS) == want
    assert local.map(seeded_job, ITEMS, desc="jobs") == want
    assert local.map(seeded_job, []) == []
    assert isinstance(local, Executor)


def test_local_workers_use_one_torch_thread(local):
    assert set(local.map(torch_threads, range(4))) == {1}


@pytest.mark.parametrize("name", ["serial", "local"])
def test_worker_exception_names_index(name, local):
    ex = local if name == "local" else make_executor(name)
    with pytest.raises(WorkerError, match=r"item 3 in 'jobs' failed:[\s\S]*ValueError: bad item 3") as info:
        ex.map(failing_job, [0, 1, 2, 3, 4], desc="jobs")
    assert info.value.index == 3 and isinstance(info.value.__cause__, ValueError)
    # An exception that cannot be pickled still reports its index and traceback.
    with pytest.raises(WorkerError, match=r"item 1 failed:[\s\S]*Unpicklable: bad handle") as info:
        ex.map(failing_job, [0, 5])
    assert info.value.index == 1 and info.value.__cause__ is None
    assert ex.map(failing_job, [0, 1]) == [0, 1]  # still usable


def test_make_executor_names():
    with pytest.raises(ValueError, match="unknown executor 'dask'; known: serial, local, ray"):
        make_executor("dask")
    ex = make_executor("local", workers=3)
    assert isinstance(ex, LocalExecutor) and ex.workers == 3
    ex.close()


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray extra not installed")
def test_ray_identical_to_serial():
    want = [seeded_job(i) for i in ITEMS]
    with make_executor("ray", workers=2) as ex:
        assert ex.map(seeded_job, ITEMS, desc="jobs") == want
        assert set(ex.map(torch_threads, range(2))) == {1}
        with pytest.raises(WorkerError, match=r"item 3 failed:[\s\S]*ValueError: bad item 3"):
            ex.map(failing_job, [0, 1, 2, 3])


def test_local_workers_die_with_a_killed_parent(tmp_path):
    """SIGKILL of the command (no clean-up runs) still ends its worker processes within seconds."""
    import os
    import signal
    import subprocess
    import sys
    import textwrap
    import time

    if not sys.platform.startswith("linux"):
        pytest.skip("parent-death signal is Linux-only")
    pid_file = tmp_path / "worker.pid"
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import os, time
        from asscg.core.executor import LocalExecutor

        def job(_):
            open({str(pid_file)!r} + ".tmp", "w").write(str(os.getpid()))
            os.replace({str(pid_file)!r} + ".tmp", {str(pid_file)!r})
            time.sleep(120)

        if __name__ == "__main__":
            LocalExecutor(1).map(job, [0])
    """))
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path)
    try:
        deadline = time.time() + 120
        while not pid_file.exists():
            assert time.time() < deadline and parent.poll() is None, "the worker never started"
            time.sleep(0.2)
        worker = int(pid_file.read_text())
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.time() + 20
        while time.time() < deadline:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                return
            time.sleep(0.2)
        os.kill(worker, signal.SIGKILL)
        pytest.fail("the worker outlived its killed parent by 20 s")
    finally:
        if parent.poll() is None:
            parent.kill()
