"""How slow-planner queries are executed: synchronously, asynchronously, or with a simulated delay.

* ``sync``: the control loop waits for the slow call (AsyncDriver's reference setting). With ``timeout_s`` the
  call runs on a worker thread and the loop stops waiting after the timeout.
* ``async``: the call runs on a worker thread while the loop continues on the cached buffer; the guidance lands
  at the first frame that starts after it is done. At most one query is in flight.
* ``delayed``: deterministic stand-in for ``async``: the call is made at the query frame (not counted in the
  frame's latency, as a parallel worker would run it) and lands ``delay_frames`` frames later (the paper's
  "+3 frames" probe).

A failed call (exception or timeout) never stops the loop; the runner falls back to CACHE within the reuse age,
else DROP, and records the reason (``FrameRecord.slow_error``; result rows count them as ``slow_fallbacks``).

Fault drills (``bench/faults.py``): ``fault_rate`` > 0 makes that fraction of slow calls fail on purpose, through
the same path a real failure takes. ``fault_kind="raise"`` raises :class:`InjectedFault` instead of calling the
slow planner; ``fault_kind="delay"`` calls it, then sleeps ``fault_delay_s`` before returning, so with a smaller
``timeout_s`` the call times out. Which calls fail is a pure function of (``fault_seed``, episode id, frame), so a drill gives the
same episodes on every executor. Real runs leave ``fault_rate`` at 0.
"""

from __future__ import annotations

import hashlib
import time
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from typing import Callable

from .protocols import Guidance

MODES = ("sync", "async", "delayed")
FAULT_KINDS = ("raise", "delay")


class InjectedFault(RuntimeError):
    """The failure a fault drill injects into a slow call (``RuntimeConfig.fault_rate``)."""


@dataclass(frozen=True)
class RuntimeConfig:
    """Slow-execution settings.

    Attributes:
        mode: "sync", "async" or "delayed".
        delay_frames: frames between a query and its guidance landing (``delayed`` mode) [frames].
        timeout_s: stop waiting for a slow call after this long [s]; None waits forever.
        max_reuse_age: largest age [frames] at which cached guidance may be used; None = unlimited.
        fault_rate: fraction [0, 1] of slow calls a fault drill makes fail (0 = none: real runs).
        fault_kind: "raise" (the call raises ``InjectedFault``) or "delay" (it returns ``fault_delay_s`` late).
        fault_delay_s: extra wall time of a delayed call [s] (``fault_kind="delay"``).
        fault_seed: seed of the drill's choice of failing calls.
    """

    mode: str = "sync"
    delay_frames: int = 0
    timeout_s: float | None = None
    max_reuse_age: int | None = None
    fault_rate: float = 0.0
    fault_kind: str = "raise"
    fault_delay_s: float = 0.0
    fault_seed: int = 0

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"runtime.mode must be one of {MODES}, got {self.mode!r}")
        if self.delay_frames < 0:
            raise ValueError(f"runtime.delay_frames must be >= 0, got {self.delay_frames}")
        if self.timeout_s is not None and self.timeout_s <= 0:
            raise ValueError(f"runtime.timeout_s must be > 0 or null, got {self.timeout_s}")
        if self.max_reuse_age is not None and self.max_reuse_age < 0:
            raise ValueError(f"runtime.max_reuse_age must be >= 0 or null, got {self.max_reuse_age}")
        if not 0.0 <= self.fault_rate <= 1.0:
            raise ValueError(f"runtime.fault_rate must be in [0, 1], got {self.fault_rate}")
        if self.fault_kind not in FAULT_KINDS:
            raise ValueError(f"runtime.fault_kind must be one of {FAULT_KINDS}, got {self.fault_kind!r}")
        if self.fault_delay_s < 0:
            raise ValueError(f"runtime.fault_delay_s must be >= 0, got {self.fault_delay_s}")


def fault_hits(config: RuntimeConfig, key: str, frame: int) -> bool:
    """Whether the drill of ``config`` makes the slow call of episode ``key`` at ``frame`` fail (deterministic)."""
    if config.fault_rate <= 0.0:
        return False
    digest = hashlib.sha256(f"{config.fault_seed}/{key}/{frame}".encode()).digest()
    return int.from_bytes(digest[:8], "little") / 2.0**64 < config.fault_rate


def with_fault(config: RuntimeConfig, fn: Callable[[], Guidance], key: str, frame: int) -> Callable[[], Guidance]:
    """``fn``, or the failing call the drill puts in its place (see the module docstring)."""
    if not fault_hits(config, key, frame):
        return fn
    if config.fault_kind == "raise":
        def failing() -> Guidance:
            raise InjectedFault(f"injected slow-planner fault (runtime.fault_rate={config.fault_rate})")
        return failing

    def delayed() -> Guidance:
        # compute first, then wait: an abandoned call only sleeps on its orphan thread, it does not run the slow
        # planner concurrently with the loop's next frames
        guidance = fn()
        time.sleep(config.fault_delay_s)
        return guidance
    return delayed


@dataclass
class SlowResult:
    """Outcome of one slow call: the guidance or the error, the frame it was issued at and its wall time [s]."""

    issued_at: int
    guidance: Guidance | None = None
    error: str = ""
    wall_s: float = 0.0


def _timed_call(fn: Callable[[], Guidance], issued_at: int) -> SlowResult:
    t0 = time.perf_counter()
    try:
        guidance = fn()
        if not isinstance(guidance, Guidance):
            raise TypeError(f"query_slow returned {type(guidance).__name__}, expected Guidance")
        return SlowResult(issued_at, guidance, "", time.perf_counter() - t0)
    except Exception as exc:  # the loop must survive any slow failure
        return SlowResult(issued_at, None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0)


@dataclass
class SlowExecutor:
    """Runs slow calls for one episode under a ``RuntimeConfig``. Call ``close()`` when the episode ends.

    ``key`` (the episode id) seeds the fault drill's choice of failing calls."""

    config: RuntimeConfig
    key: str = ""
    _pool: ThreadPoolExecutor | None = None
    _inflight: tuple[int, Future, float] | None = None
    _scheduled: list[tuple[int, SlowResult]] = field(default_factory=list)

    def _worker(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="asscg-slow")
        return self._pool

    @property
    def pending(self) -> bool:
        return self._inflight is not None or bool(self._scheduled)

    def call_now(self, fn: Callable[[], Guidance], frame: int) -> SlowResult:
        """Synchronous call, honouring ``timeout_s``."""
        fn = with_fault(self.config, fn, self.key, frame)
        if self.config.timeout_s is None:
            return _timed_call(fn, frame)
        t0 = time.perf_counter()
        future = self._worker().submit(_timed_call, fn, frame)
        try:
            return future.result(timeout=self.config.timeout_s)
        except FutureTimeout:
            # The worker thread cannot be killed; it finishes in the background and its result is discarded.
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            return SlowResult(frame, None, f"timeout after {self.config.timeout_s:.3f} s", time.perf_counter() - t0)

    def submit(self, fn: Callable[[], Guidance], frame: int) -> tuple[SlowResult | None, float]:
        """Start a query without waiting (``async`` / ``delayed``).

        Returns:
            (result, loop_s): the result at once for ``delayed`` with delay 0 (else None), and the slow time
            [s] spent on the calling thread (``delayed`` computes there; ``async`` spends none).
        """
        fn = with_fault(self.config, fn, self.key, frame)
        if self.config.mode == "delayed":
            result = _timed_call(fn, frame)
            if self.config.delay_frames == 0:
                return result, result.wall_s
            self._scheduled.append((frame + self.config.delay_frames, result))
            return None, result.wall_s
        self._inflight = (frame, self._worker().submit(_timed_call, fn, frame), time.perf_counter())
        return None, 0.0

    def poll(self, frame: int) -> list[SlowResult]:
        """Results that land at the start of ``frame``."""
        landed: list[SlowResult] = []
        if self._scheduled:
            due = [r for f, r in self._scheduled if f <= frame]
            self._scheduled = [(f, r) for f, r in self._scheduled if f > frame]
            landed.extend(due)
        if self._inflight is not None:
            issued, future, t_submit = self._inflight
            waited = time.perf_counter() - t_submit
            if future.done():
                landed.append(future.result())
                self._inflight = None
            elif self.config.timeout_s is not None and waited > self.config.timeout_s:
                # Abandon the call: its thread finishes in the background and the result is discarded.
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
                self._inflight = None
                landed.append(SlowResult(issued, None, f"timeout after {self.config.timeout_s:.3f} s", waited))
        return landed

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        self._inflight = None
        self._scheduled = []
