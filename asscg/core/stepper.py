"""The one frame step: every episode of every suite, and every tool that re-simulates, runs through it.

An :class:`EpisodeStepper` owns one episode: the benchmark (the world), the adapter (the fast-slow planner),
the guidance buffer and the slow executor. A frame has two halves so that the gate can sit between them, and a
driver (``asscg.core.runner``) can interleave many episodes and batch their gate calls:

* :meth:`EpisodeStepper.observe` lands finished slow calls, encodes, computes the cues and returns the
  frame's :class:`~asscg.core.protocols.GateInput`;
* :meth:`EpisodeStepper.apply` resolves the gate's decision against the buffer, runs the slow planner (costly
  action only) and the fast planner, and steps the world.

After the last frame :meth:`EpisodeStepper.finish` scores the episode (the benchmark's one scoring recipe) and
returns the :class:`~asscg.core.records.EpisodeRecord`. A failure of the encoder, the fast planner or the world
ends the episode, recorded as failed with its reason (score 0), never dropped; a slow failure falls back to
reusing the buffer (within the reuse age) or to the null action.

:meth:`EpisodeStepper.fork` (suites that declare ``Capability.FORK``) snapshots world, adapter and buffer, so a
tool can roll the rest of an episode out under another action from any frame (``asscg nuplan-like intervals``).

Latency: ``frame_s`` is the planner's end-to-end time for the frame (encode + cues + gate + the slow call when
the loop waits for it + fast plan), each part measured with ``time.perf_counter``; the world step is timed
separately (``step_s``) because it is the simulator, not the planner. The halves keep per-episode state only,
so a batched driver (N scenes in lock-step, one forward pass across them) can be added on top of this class.
"""

from __future__ import annotations

import copy
import time
from typing import Any

from .config import ConfigError
from .actions import QCD_SPACE, ActionSpace
from .buffer import GuidanceBuffer
from .protocols import ContractError, Decision, EpisodeContext, GateInput, Scenario, ScoreBreakdown
from .records import EpisodeRecord, FrameRecord
from .runtime import RuntimeConfig, SlowExecutor, SlowResult


def episode_id(scenario: Scenario, policy_name: str, rollout: int) -> str:
    return f"{scenario.scene_id}/{policy_name}/{rollout}"


class EpisodeStepper:
    """One episode of ``scenario``, stepped frame by frame.

    Args:
        benchmark: a ``ClosedLoopBenchmark`` (one-shot suites are wrapped, ``asscg.core.oneshot``).
        adapter: a ``ClosedLoopAdapter``.
        space: the gate's action space (its rules resolve proposals).
        policy_name: row name, part of the episode id.
        seed: the rollout seed passed to ``benchmark.reset``.
        rollout: rollout index, part of the episode id.
        runtime: slow execution mode, delays, timeout and maximum reuse age [frames].
        keep_features: keep the gate's inputs per frame (needed to log training data).
        privileged: pass the benchmark's ``privileged_state()`` to the gate (oracle rows; the suite must declare
            ``Capability.PRIVILEGED_STATE``).
        forkable: the suite declares ``Capability.FORK`` (benchmark and adapter have ``fork()``).
    """

    def __init__(self, benchmark: Any, adapter: Any, scenario: Scenario, *, space: ActionSpace = QCD_SPACE,
                 policy_name: str = "", seed: int = 0, rollout: int = 0, runtime: RuntimeConfig = RuntimeConfig(),
                 keep_features: bool = False, privileged: bool = False, forkable: bool = False):
        self.benchmark, self.adapter, self.scenario, self.space = benchmark, adapter, scenario, space
        self.runtime, self.keep_features, self.privileged, self.forkable = runtime, keep_features, privileged, forkable
        self.record = EpisodeRecord(episode_id(scenario, policy_name, rollout), scenario.scene_id,
                                    scenario.scenario_type, scenario.split, policy_name, rollout, seed,
                                    meta={"runtime": runtime.mode, "delay_frames": runtime.delay_frames})
        self.buffer = GuidanceBuffer(adapter.guidance_dim, runtime.max_reuse_age, space)
        self.slow = SlowExecutor(runtime, key=self.record.episode_id)
        self.t = 0
        self.obs: Any = None
        self.failure = ""
        self.done = False
        self._frame: tuple[FrameRecord, GateInput, Any] | None = None

    # -- the episode ------------------------------------------------------------------------------------------

    @property
    def context(self) -> EpisodeContext:
        return EpisodeContext(self.scenario, self.record.seed, self.benchmark.n_frames)

    def start(self) -> "EpisodeStepper":
        """Reset world and adapter; a failure here ends the episode at once (``done``)."""
        try:
            self.obs = self.benchmark.reset(self.scenario, self.record.seed)
            self.adapter.reset(self.scenario)
        except Exception as exc:
            self.fail(f"{type(exc).__name__}: {exc}")
        return self

    def fail(self, reason: str) -> None:
        """End the episode as failed (a policy that raised, a reset that failed); the first reason is kept."""
        self.failure = self.failure or reason
        self.done = True
        self._frame = None

    @property
    def tokens(self):
        """This frame's scene tokens (after :meth:`observe`)."""
        return None if self._frame is None else self._frame[2]

    def observe(self) -> GateInput | None:
        """First half of frame t: land finished slow calls, encode, cues. ``None`` once the episode is over."""
        if self.done:
            return None
        t, adapter = self.t, self.adapter
        rec = FrameRecord(frame=t, proposed=-1, action=-1)
        # Guidance that finishes on a worker lands here; its compute happened off the loop thread.
        self._land(self.slow.poll(t), rec, timed=False)
        try:
            t0 = time.perf_counter()
            tokens = adapter.encode(self.obs)
            if tokens.tokens.shape[1] != adapter.token_dim:
                raise ContractError(f"{adapter.name}: SceneTokens.tokens has {tokens.tokens.shape[1]} features, "
                                    f"adapter.token_dim is {adapter.token_dim}")
            cues = adapter.cues(self.obs, tokens, self.buffer.view(t))
            if cues.vector.shape[0] != adapter.cue_dim:
                raise ContractError(f"{adapter.name}: GateCues.vector has {cues.vector.shape[0]} entries, "
                                    f"adapter.cue_dim is {adapter.cue_dim}")
            rec.encode_s = time.perf_counter() - t0
        except Exception as exc:
            self.fail(f"frame {t}: encoder failed: {type(exc).__name__}: {exc}")
            return None
        buffer = self.buffer
        dt = buffer.age(t) or 0
        reference = buffer.reference()
        privileged = self.benchmark.privileged_state() if self.privileged else None
        inp = GateInput(t, tokens, reference, buffer.empty, dt, cues, privileged)
        rec.signals = dict(cues.signals)
        if self.keep_features:
            rec.tokens, rec.mask = tokens.tokens, tokens.mask
            rec.buffer_latent, rec.dt, rec.cues = reference.copy(), dt, cues.vector
        self._frame = (rec, inp, tokens)
        return inp

    def apply(self, decision: Decision, gate_s: float = 0.0) -> bool:
        """Second half of frame t: resolve ``decision``, slow call (costly action only), fast plan, world step.
        Returns ``done``."""
        if self._frame is None:
            raise RuntimeError("EpisodeStepper.apply called without observe()")
        rec, _, tokens = self._frame
        self._frame = None
        t, obs, space, buffer = self.t, self.obs, self.space, self.buffer
        rec.gate_s = gate_s
        resolution = buffer.resolve(decision.action, t)
        rec.proposed, rec.action, rec.forced = resolution.proposed, resolution.applied, resolution.reason
        rec.log_prob, rec.probs = decision.log_prob, decision.probs
        rec.h_norm = float(decision.extras.get("h_norm", 0.0))
        rec.temperature = float(decision.extras.get("temperature", 1.0))
        rec.epsilon = float(decision.extras.get("epsilon", 0.0))
        applied = rec.action
        blocked_s = 0.0  # slow time the control loop waited for
        if applied == space.costly:
            query = lambda: self.adapter.query_slow(obs, tokens)  # noqa: E731 - bound to this frame's inputs
            if self.runtime.mode == "sync":
                res = self.slow.call_now(query, t)
                blocked_s = res.wall_s
                self._land([res], rec)
                applied = applied if res.guidance is not None else buffer.fallback(t)
            elif self.slow.pending:
                # The async runtime cannot issue a second call: no query happened, none is counted or charged.
                rec.slow_pending = True
                rec.action = applied = buffer.fallback(t)
                rec.forced = "slow_pending"
            else:
                # delayed mode computes on this thread; a parallel worker would hide that time, so not blocked_s
                res, loop_s = self.slow.submit(query, t)
                rec.slow_s += loop_s
                if res is not None:  # delayed mode with delay 0: the loop did wait for it, as in sync mode
                    blocked_s = loop_s
                    self._land([res], rec, timed=False)
                    applied = applied if res.guidance is not None else buffer.fallback(t)
                else:
                    applied = buffer.fallback(t)
        if applied == space.costly:
            rec.used = "fresh"
        elif applied == space.null or buffer.empty:
            rec.used, applied = "drop", space.null
        else:
            rec.used = "cache"
        guidance = buffer.read(applied, t)
        rec.guidance_age = -1 if guidance is None else int(guidance.age)
        try:
            t0 = time.perf_counter()
            plan = self.adapter.plan_fast(obs, tokens, guidance)
            rec.fast_s = time.perf_counter() - t0
        except Exception as exc:
            self.record.frames.append(rec)
            self.fail(f"frame {t}: fast planner failed: {type(exc).__name__}: {exc}")
            return True
        # Planner latency = what the control loop waits for: encoder + cues + gate + blocking slow call + fast plan
        # (not the simulator, not slow work a worker hides). Summed from parts because a lockstep driver interleaves
        # episodes; the gate's time is the driver's (a batched gate call is shared between episodes).
        rec.frame_s = rec.encode_s + rec.gate_s + blocked_s + rec.fast_s
        self.record.frames.append(rec)
        try:
            t0 = time.perf_counter()
            outcome = self.benchmark.step(plan)
            rec.step_s = time.perf_counter() - t0
        except Exception as exc:
            self.fail(f"frame {t}: world step failed: {type(exc).__name__}: {exc}")
            return True
        rec.components = dict(outcome.components)
        self.obs = outcome.observation
        self.t += 1
        self.done = bool(outcome.done) or self.t >= self.benchmark.n_frames
        return self.done

    def finish(self) -> EpisodeRecord:
        """Score the episode (once) and return its record; frames keep the running per-frame metric values."""
        self.slow.close()
        ep = self.record
        if self.failure:
            ep.result = ScoreBreakdown(0.0, {}, True, self.failure)
            return ep
        try:
            ep.result = self.benchmark.score(ep)
        except Exception as exc:
            ep.result = ScoreBreakdown(0.0, {}, True, f"scoring failed: {type(exc).__name__}: {exc}")
            return ep
        for name, values in ep.result.per_frame.items():
            for rec in ep.frames:
                if rec.frame < len(values):
                    rec.components = {**rec.components, name: float(values[rec.frame])}
        return ep

    def fork(self) -> "EpisodeStepper":
        """An independent stepper continuing from this frame's state (world, adapter, buffer, record so far).

        Raises:
            ContractError: the suite did not declare ``Capability.FORK``, or a slow call is in flight.
        """
        if not self.forkable:
            raise ContractError(f"forking an episode needs the suite of benchmark {self.benchmark.name!r} to "
                                "declare the 'fork' capability")
        if self.slow.pending:
            raise ContractError("cannot fork an episode while a slow call is in flight (use the sync runtime)")
        other = copy.copy(self)
        other.benchmark, other.adapter = self.benchmark.fork(), self.adapter.fork()
        other.buffer = self.buffer.snapshot()
        other.slow = SlowExecutor(self.runtime, key=self.record.episode_id)
        other.record = copy.deepcopy(self.record)
        other._frame = None
        return other

    # -- helpers ----------------------------------------------------------------------------------------------

    def _land(self, results: list[SlowResult], rec: FrameRecord, *, timed: bool = True) -> None:
        for res in results:
            if timed:
                rec.slow_s += res.wall_s
            if res.guidance is not None:
                # Age counts from the frame the query was issued: that is when the guidance described the scene.
                self.buffer.write(res.guidance, res.issued_at)
                rec.intent, rec.slow_compute_s = res.guidance.intent, float(res.guidance.compute_s)
                rec.guidance_lag = rec.frame - res.issued_at
            else:
                rec.slow_error = res.error


def run_stepper(stepper: EpisodeStepper, policy: Any) -> EpisodeRecord:
    """Drive one started stepper with a gate policy to the end; a policy that raises fails the episode, except
    with a ``ConfigError``, which is raised: the run is misconfigured and every episode would fail alike."""
    try:
        policy.reset(stepper.context)
    except Exception as exc:
        stepper.fail(f"{type(exc).__name__}: {exc}")
    while (inp := stepper.observe()) is not None:
        try:
            t0 = time.perf_counter()
            decision = policy.act(inp)
            gate_s = time.perf_counter() - t0
        except ConfigError:
            raise  # a misconfigured run (e.g. a row reading a signal no adapter offers) fails every episode alike
        except Exception as exc:
            stepper.fail(f"{type(exc).__name__}: {exc}")
            break
        stepper.apply(decision, gate_s)
    return stepper.finish()
