"""Run "these episodes" (any list of independent jobs) serially, on a local process pool, or on Ray.

All executors share one contract: ``map(fn, items)`` returns ``[fn(item) for item in items]`` in input order,
so identical inputs give identical results whichever executor runs them (jobs seed themselves from their item,
never from global state). ``fn`` must be a picklable top-level callable and items and results picklable.
A job that raises makes ``map`` raise ``WorkerError`` naming the item's index, with the job's exception (when
picklable) as ``__cause__`` and its remote traceback in the message.

Worker processes run torch with one intra-op thread, so W workers use W cores rather than W x cores.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import select
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Protocol, Sequence, TypeVar, runtime_checkable

from tqdm.auto import tqdm

T = TypeVar("T")
R = TypeVar("R")

EXECUTORS = ("serial", "local", "ray")
# Below this many items a progress bar is noise.
_PROGRESS_MIN_ITEMS = 4


class WorkerError(RuntimeError):
    """A job failed inside an executor.

    Attributes:
        index: position of the failing item in ``items``.
    """

    def __init__(self, message: str, index: int):
        super().__init__(message)
        self.index = index


@runtime_checkable
class Executor(Protocol):
    """Maps a function over independent items.

    Lifecycle: build with ``make_executor``; call ``map`` any number of times; ``close`` (or use as a context
    manager) to release workers.
    """

    def map(self, fn: Callable[[T], R], items: Sequence[T], *, desc: str = "") -> list[R]:
        """Return ``[fn(x) for x in items]`` in input order.

        Args:
            fn: picklable top-level callable.
            items: picklable inputs.
            desc: label of a progress bar, shown when given and there are more than a few items.

        Raises:
            WorkerError: the first failing item (by completion), naming its index.
        """
        ...

    def close(self) -> None:
        """Release workers (idempotent)."""
        ...


# -------------------------------------------------------------------------------------------------- job wrapper


def _watch_parent(pid: int) -> None:
    """End this worker as soon as process ``pid`` (the command that owns the pool) is gone, so a SIGKILLed command
    leaves no workers running. The fork server cannot do it: every worker holds its liveness pipe open, so it
    outlives the command as long as they do (and the kernel's parent-death signal names the fork server)."""
    try:
        fd = os.pidfd_open(pid)  # Linux >= 5.3: readable once the process exits
        select.select([fd], [], [])
    except (AttributeError, OSError):
        while True:  # elsewhere: poll
            time.sleep(1.0)
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            except PermissionError:
                pass
    os._exit(1)


def _init_worker(owner: int | None = None) -> None:
    import torch

    if owner is not None:
        threading.Thread(target=_watch_parent, args=(owner,), daemon=True, name="asscg-owner-watch").start()
    torch.set_num_threads(1)


def _run_job(fn: Callable, index: int, item: Any) -> tuple[bool, Any]:
    """Run one job; return (True, result) or (False, (exception or None, formatted traceback)).

    Errors travel as values so that an unpicklable exception cannot break the pool or hide the index.
    """
    try:
        return True, fn(item)
    except Exception as exc:
        tb = traceback.format_exc()
        try:
            pickle.dumps(exc)
        except Exception:
            exc = None
        return False, (exc, tb)


def _raise_failure(index: int, payload: tuple[BaseException | None, str], desc: str) -> None:
    exc, tb = payload
    what = f" in {desc!r}" if desc else ""
    raise WorkerError(f"item {index}{what} failed:\n{tb.rstrip()}", index) from exc


def _progress(n: int, desc: str):
    return tqdm(total=n, desc=desc, disable=not desc or n < _PROGRESS_MIN_ITEMS, leave=False)


# ---------------------------------------------------------------------------------------------------- executors


class _Closable:
    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SerialExecutor(_Closable):
    """Runs every job in the calling process (no isolation, no torch thread change); the reference."""

    def map(self, fn, items, *, desc: str = "") -> list:
        """Inherited, see ``Executor.map``."""
        results = []
        with _progress(len(items), desc) as bar:
            for i, item in enumerate(items):
                ok, value = _run_job(fn, i, item)
                if not ok:
                    _raise_failure(i, value, desc)
                results.append(value)
                bar.update()
        return results


class LocalExecutor(_Closable):
    """A process pool on this machine, kept alive across ``map`` calls until ``close``.

    The default start method is ``forkserver``: the server process imports torch once (about 1.2-1.6 s, once per
    Python process) and each pool then starts in about 0.02 s. Plain ``fork`` starts in 0.02 s too but copies
    the caller's threads' locks (async slow-planner threads, tqdm's monitor, Ray), which can deadlock a child;
    ``spawn`` costs the torch import in every worker.

    Args:
        workers: pool size; None means ``os.cpu_count()``.
        start_method: "forkserver" (default), "spawn" or "fork".
    """

    def __init__(self, workers: int | None = None, start_method: str = "forkserver"):
        self.workers = max(1, int(workers or os.cpu_count() or 1))
        if start_method not in mp.get_all_start_methods():
            raise ValueError(f"start_method {start_method!r} is unavailable; choose from {mp.get_all_start_methods()}")
        self.start_method = start_method
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self, fn: Callable) -> ProcessPoolExecutor:
        if self._pool is None:
            ctx = mp.get_context(self.start_method)
            if self.start_method == "forkserver":
                # Takes effect only before the (process-wide) server starts; "__main__" keeps script-defined fns.
                ctx.set_forkserver_preload(["__main__", "torch", "numpy", getattr(fn, "__module__", "") or "torch"])
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker,
                                             initargs=(os.getpid(),))
        return self._pool

    def map(self, fn, items, *, desc: str = "") -> list:
        """Inherited, see ``Executor.map``."""
        items = list(items)
        if not items:
            return []
        pool = self._get_pool(fn)
        futures: dict[Future, int] = {pool.submit(_run_job, fn, i, item): i for i, item in enumerate(items)}
        results: list[Any] = [None] * len(items)
        pending = set(futures)
        with _progress(len(items), desc) as bar:
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in sorted(done, key=futures.get):
                        i = futures[fut]
                        try:
                            ok, value = fut.result()
                        except BrokenProcessPool as exc:
                            self._pool = None  # a dead pool cannot be reused
                            raise WorkerError(f"item {i} failed: a worker process died ({exc})", i) from exc
                        if not ok:
                            _raise_failure(i, value, desc)
                        results[i] = value
                        bar.update()
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
        return results

    def close(self) -> None:
        """Inherited, see ``Executor.close``."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class RayExecutor(_Closable):
    """Runs jobs as Ray tasks (one CPU each), on a running cluster or a local one started on first use.

    Args:
        address: Ray cluster address ("auto", "ray://host:port"); None starts a local instance if Ray is not
            initialised yet.
        num_cpus: CPUs of a locally started instance (None: all).
        runtime_env: Ray runtime environment of the jobs. None on a locally started instance gives the workers
            this process's import path, so that jobs defined outside installed packages (scripts, tests) resolve.
    """

    def __init__(self, address: str | None = None, num_cpus: int | None = None, runtime_env: dict | None = None):
        try:
            import ray
        except ImportError:
            raise ImportError("executor 'ray' needs the optional extra: pip install 'asscg[ray]'") from None
        self._ray = ray
        self._owns_ray = False
        if not ray.is_initialized():
            if address is None and runtime_env is None:
                runtime_env = {"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in sys.path if os.path.isdir(p))}}
            ray.init(
                address=address,
                num_cpus=num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                runtime_env=runtime_env,
            )
            self._owns_ray = True
        self._task = ray.remote(num_cpus=1)(_ray_job)

    def map(self, fn, items, *, desc: str = "") -> list:
        """Inherited, see ``Executor.map``."""
        ray = self._ray
        items = list(items)
        if not items:
            return []
        fn_ref = ray.put(fn)
        refs = [self._task.remote(fn_ref, i, item) for i, item in enumerate(items)]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(items)
        pending = list(refs)
        with _progress(len(items), desc) as bar:
            try:
                while pending:
                    done, pending = ray.wait(pending, num_returns=min(len(pending), 16), timeout=1.0)
                    for ref in sorted(done, key=index.get):
                        i = index[ref]
                        try:
                            ok, value = ray.get(ref)
                        except ray.exceptions.RayError as exc:  # worker crash, object loss, ...
                            raise WorkerError(f"item {i} failed in Ray: {exc}", i) from exc
                        if not ok:
                            _raise_failure(i, value, desc)
                        results[i] = value
                        bar.update()
            except BaseException:
                for ref in pending:
                    ray.cancel(ref)
                raise
        return results

    def close(self) -> None:
        """Shut Ray down if this executor started it."""
        if self._owns_ray and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns_ray = False


def _ray_job(fn: Callable, index: int, item: Any) -> tuple[bool, Any]:
    # Ray reuses worker processes; setting the thread count each time is cheap and idempotent.
    _init_worker()
    return _run_job(fn, index, item)


def make_executor(name: str, workers: int | None = None) -> Executor:
    """Build an executor by name: "serial", "local" (process pool of ``workers``) or "ray" (``num_cpus=workers``).

    Raises:
        ValueError: unknown name (lists the known ones).
        ImportError: "ray" without the optional extra installed.
    """
    if name == "serial":
        return SerialExecutor()
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(num_cpus=workers)
    raise ValueError(f"unknown executor {name!r}; known: {', '.join(EXECUTORS)}")
