"""The episode loop (closed loop) and the scene loop (one shot), with latency accounting in one place.

Closed loop, per frame: land finished slow calls -> encode -> cues -> gate -> resolve against the buffer ->
(QUERY only) slow call -> fast plan -> world step. A frame that does not QUERY does not run the slow planner.
A slow failure falls back to CACHE (within the reuse age) or DROP; a failure of the fast planner, the encoder or
the world ends the episode, which is recorded as failed (score 0) with its reason, never dropped.

Latency: ``frame_s`` is the planner's end-to-end time for the frame (encode + cues + gate + the slow call when
the loop waits for it + fast plan), each part measured with ``time.perf_counter``; the world step is timed
separately (``step_s``) because it is the simulator, not the planner.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

from .actions import QCD, Binary
from .buffer import GuidanceBuffer
from .protocols import (
    ClosedLoopAdapter,
    ClosedLoopBenchmark,
    ContractError,
    EpisodeContext,
    GateCues,
    GateInput,
    OneShotAdapter,
    OneShotBenchmark,
    Scenario,
    ScoreBreakdown,
)
from .records import EpisodeArrays, EpisodeRecord, FrameRecord
from .runtime import RuntimeConfig, SlowExecutor, SlowResult


def episode_id(scenario: Scenario, policy_name: str, rollout: int) -> str:
    return f"{scenario.scene_id}/{policy_name}/{rollout}"


def _privileged_state(benchmark: Any, privileged: bool) -> Any:
    """The benchmark's internal state for privileged (oracle) policies; None for everyone else."""
    if not privileged:
        return None
    getter = getattr(benchmark, "privileged_state", None)
    if getter is None:
        raise ContractError(f"a privileged policy needs benchmark {getattr(benchmark, 'name', '?')!r} "
                            "to provide privileged_state()")
    return getter()


def run_episode(
    benchmark: ClosedLoopBenchmark,
    adapter: ClosedLoopAdapter,
    policy: Any,
    scenario: Scenario,
    *,
    seed: int = 0,
    rollout: int = 0,
    runtime: RuntimeConfig = RuntimeConfig(),
    keep_features: bool = False,
) -> EpisodeRecord:
    """Run one closed-loop episode of ``scenario`` with a gate ``policy``.

    Args:
        seed: the rollout seed (behaviour sampling and any stochastic policy draw from it).
        rollout: rollout index, part of the episode id.
        runtime: slow execution mode, delays, timeout and maximum reuse age [frames].
        keep_features: keep the gate's inputs per frame (needed to log training data).
    """
    steps = episode_steps(benchmark, adapter, scenario, policy_name=policy.name, seed=seed, rollout=rollout,
                          runtime=runtime, keep_features=keep_features, privileged=policy.privileged)
    try:
        policy.reset(EpisodeContext(scenario, seed, benchmark.n_frames))
        inp = next(steps)
    except StopIteration as stop:
        return stop.value
    except Exception as exc:  # a policy that cannot start: the episode is recorded as failed
        return _driver_failure(steps, exc)
    while True:
        try:
            t0 = time.perf_counter()
            decision = policy.act(inp)
            gate_s = time.perf_counter() - t0
        except Exception as exc:
            return _driver_failure(steps, exc)
        try:
            inp = steps.send((decision, gate_s))
        except StopIteration as stop:
            return stop.value


def run_episodes_lockstep(
    worlds: Sequence[tuple[ClosedLoopBenchmark, ClosedLoopAdapter]],
    policy: Any,
    scenario: Scenario,
    *,
    seeds: Sequence[int],
    rollouts: Sequence[int],
    runtime: RuntimeConfig = RuntimeConfig(),
    keep_features: bool = False,
) -> list[EpisodeRecord]:
    """Run several rollouts of one scene in lockstep, one batched gate call per frame for all of them.

    Each rollout needs its own (benchmark, adapter) pair (e.g. deep copies). ``policy`` must offer
    ``reset_batch(contexts)`` and ``act_batch({slot: GateInput}) -> {slot: Decision}`` (``LearnedGate`` does);
    results equal ``run_episode`` per rollout up to float rounding of the batched network.
    """
    if not (len(worlds) == len(seeds) == len(rollouts)):
        raise ValueError("run_episodes_lockstep: worlds, seeds and rollouts must have the same length")
    gens = [episode_steps(b, a, scenario, policy_name=policy.name, seed=s, rollout=r, runtime=runtime,
                          keep_features=keep_features, privileged=policy.privileged)
            for (b, a), s, r in zip(worlds, seeds, rollouts)]
    results: dict[int, EpisodeRecord] = {}
    pending: dict[int, GateInput] = {}
    policy.reset_batch([EpisodeContext(scenario, s, worlds[0][0].n_frames) for s in seeds])
    for i, g in enumerate(gens):
        try:
            pending[i] = next(g)
        except StopIteration as stop:
            results[i] = stop.value
    while pending:
        try:
            t0 = time.perf_counter()
            decisions = policy.act_batch(pending)
            gate_s = (time.perf_counter() - t0) / len(pending)  # the batched call's cost, shared
        except Exception as exc:
            for i in list(pending):
                results[i] = _driver_failure(gens[i], exc)
            break
        for i in list(pending):
            try:
                pending[i] = gens[i].send((decisions[i], gate_s))
            except StopIteration as stop:
                results[i] = stop.value
                del pending[i]
    return [results[i] for i in range(len(gens))]


def _driver_failure(steps, exc: Exception) -> EpisodeRecord:
    try:
        steps.throw(exc)
    except StopIteration as stop:
        return stop.value
    raise RuntimeError("episode generator did not finish after a policy failure")  # pragma: no cover


def episode_steps(benchmark, adapter, scenario: Scenario, *, policy_name: str, seed: int, rollout: int,
                  runtime: RuntimeConfig, keep_features: bool, privileged: bool):
    """The episode loop as a generator: yields each frame's ``GateInput``, receives ``(Decision, gate_s)``,
    returns the finished ``EpisodeRecord``. ``run_episode`` and ``run_episodes_lockstep`` drive it."""
    ep = EpisodeRecord(episode_id(scenario, policy_name, rollout), scenario.scene_id, scenario.scenario_type,
                       scenario.split, policy_name, rollout, seed, meta={"runtime": runtime.mode,
                                                                         "delay_frames": runtime.delay_frames})
    buffer = GuidanceBuffer(adapter.guidance_dim, runtime.max_reuse_age)
    slow = SlowExecutor(runtime)
    failure = ""
    try:
        obs = benchmark.reset(scenario, seed)
        adapter.reset(scenario)
        for t in range(benchmark.n_frames):
            frame = _frame_begin(benchmark, adapter, buffer, slow, obs, t, keep_features, privileged)
            if isinstance(frame, str):
                failure = frame
                break
            rec, inp, tokens = frame
            decision, rec.gate_s = yield inp
            obs, done, failure = _frame_end(benchmark, adapter, buffer, slow, obs, t, rec, inp, tokens, decision)
            ep.frames.append(rec)
            if failure or done:
                break
    except Exception as exc:  # reset / policy failures: the episode is recorded as failed
        failure = failure or f"{type(exc).__name__}: {exc}"
    finally:
        slow.close()
    if failure:
        ep.result = ScoreBreakdown(0.0, {}, True, failure)
        return ep
    try:
        ep.result = benchmark.score(ep)
    except Exception as exc:
        ep.result = ScoreBreakdown(0.0, {}, True, f"scoring failed: {type(exc).__name__}: {exc}")
        return ep
    for name, values in ep.result.per_frame.items():
        values = np.asarray(values)
        for rec in ep.frames:
            if rec.frame < len(values):
                rec.components = {**rec.components, name: float(values[rec.frame])}
    return ep


def _land(buffer: GuidanceBuffer, results: list[SlowResult], rec: FrameRecord, *, timed: bool = True) -> None:
    for res in results:
        if timed:
            rec.slow_s += res.wall_s
        if res.guidance is not None:
            # Age counts from the frame the query was issued: that is when the guidance described the scene.
            buffer.write(res.guidance.latent, res.issued_at)
        else:
            rec.slow_error = res.error


def _fallback(buffer: GuidanceBuffer, t: int) -> str:
    age = buffer.age(t)
    if age is not None and (buffer.max_reuse_age is None or age <= buffer.max_reuse_age):
        return "cache"
    return "drop"


def _frame_begin(benchmark, adapter, buffer, slow, obs, t, keep_features, privileged):
    """Land finished slow calls, encode, collect cues: -> (record, GateInput, tokens), or a failure string."""
    rec = FrameRecord(frame=t, proposed=-1, action=-1)
    # Guidance that finishes on a worker lands here; its compute happened off the loop thread.
    _land(buffer, slow.poll(t), rec, timed=False)
    try:
        t0 = time.perf_counter()
        tokens = adapter.encode(obs)
        cues = adapter.cues(obs, tokens) if hasattr(adapter, "cues") else GateCues()
        rec.encode_s = time.perf_counter() - t0
        if tokens.tokens.shape[1] != adapter.token_dim:
            raise ContractError(f"{adapter.name}: SceneTokens.tokens has {tokens.tokens.shape[1]} features, "
                                f"adapter.token_dim is {adapter.token_dim}")
    except Exception as exc:
        return f"frame {t}: encoder failed: {type(exc).__name__}: {exc}"
    dt = buffer.age(t) or 0
    inp = GateInput(t, tokens, buffer.reference(), buffer.empty, dt, cues, _privileged_state(benchmark, privileged))
    rec.signals = dict(cues.signals)
    if keep_features:
        rec.tokens, rec.mask = tokens.tokens, tokens.mask
        rec.buffer_latent, rec.dt, rec.cues = buffer.reference().copy(), dt, cues.vector
    return rec, inp, tokens


def _frame_end(benchmark, adapter, buffer, slow, obs, t, rec, inp, tokens, decision):
    """Resolve the decision, run the slow (QUERY only) and fast planners, step the world."""
    resolution = buffer.resolve(decision.action, t)
    rec.proposed, rec.action, rec.forced = int(resolution.proposed), int(resolution.applied), resolution.reason
    rec.log_prob, rec.probs = decision.log_prob, decision.probs
    rec.h_norm = float(decision.extras.get("h_norm", 0.0))
    rec.temperature = float(decision.extras.get("temperature", 1.0))
    rec.epsilon = float(decision.extras.get("epsilon", 0.0))
    used = {QCD.CACHE: "cache", QCD.DROP: "drop"}.get(QCD(rec.action), "fresh")
    blocked_s = 0.0  # slow time the control loop waited for
    if rec.action == QCD.QUERY:
        query = lambda: adapter.query_slow(obs, tokens)  # noqa: E731 - bound to this frame's inputs
        if slow.config.mode == "sync":
            res = slow.call_now(query, t)
            blocked_s = res.wall_s
            _land(buffer, [res], rec)
            used = "fresh" if res.guidance is not None else _fallback(buffer, t)
        elif slow.pending:
            rec.slow_pending = True
            used = _fallback(buffer, t)
        else:
            # delayed mode computes on this thread; a parallel worker would hide that time, so it is not blocked_s
            res, loop_s = slow.submit(query, t)
            rec.slow_s += loop_s
            if res is not None:  # delayed mode with delay 0: the loop did wait for it, as in sync mode
                blocked_s = loop_s
                _land(buffer, [res], rec, timed=False)
                used = "fresh" if res.guidance is not None else _fallback(buffer, t)
            else:
                used = _fallback(buffer, t)
    rec.used = used
    guidance = None if used == "drop" else buffer.read(QCD.CACHE)
    rec.guidance_age = -1 if used == "drop" else int(buffer.age(t))
    try:
        t0 = time.perf_counter()
        plan = adapter.plan_fast(obs, tokens, guidance)
        rec.fast_s = time.perf_counter() - t0
    except Exception as exc:
        return obs, True, f"frame {t}: fast planner failed: {type(exc).__name__}: {exc}"
    # Planner latency = what the control loop waits for: encoder + cues + gate + blocking slow call + fast plan
    # (not the simulator, not slow work a worker hides). Summed from parts because a lockstep driver interleaves
    # episodes; the gate's time is the driver's (a batched gate call is shared between episodes).
    rec.frame_s = rec.encode_s + rec.gate_s + blocked_s + rec.fast_s
    try:
        t0 = time.perf_counter()
        outcome = benchmark.step(plan)
        rec.step_s = time.perf_counter() - t0
    except Exception as exc:
        return obs, True, f"frame {t}: world step failed: {type(exc).__name__}: {exc}"
    rec.components = dict(outcome.components)
    return outcome.observation, bool(outcome.done), ""


def episode_arrays(benchmark: ClosedLoopBenchmark, ep: EpisodeRecord) -> EpisodeArrays:
    """Pack an episode run with ``keep_features=True`` with its reward-shaping terms."""
    shaping = benchmark.shaping([f.components for f in ep.frames])
    return EpisodeArrays.from_record(ep, shaping.potentials, shaping.terminal)


def run_scene(
    benchmark: OneShotBenchmark,
    adapter: OneShotAdapter,
    policy: Any,
    scenario: Scenario,
    *,
    seed: int = 0,
    rollout: int = 0,
    keep_features: bool = False,
) -> EpisodeRecord:
    """One-shot: the fast branch always runs (it feeds the gate); the slow branch runs only on SLOW."""
    ep = EpisodeRecord(episode_id(scenario, policy.name, rollout), scenario.scene_id, scenario.scenario_type,
                       scenario.split, policy.name, rollout, seed)
    rec = FrameRecord(frame=0, proposed=-1, action=-1)
    ep.frames.append(rec)
    try:
        scene = benchmark.load(scenario)
        policy.reset(EpisodeContext(scenario, seed, 1))
        t_frame = time.perf_counter()
        t0 = time.perf_counter()
        trajectory, tokens, cues = adapter.run_fast(scene)
        rec.fast_s = time.perf_counter() - t0
        null = np.zeros(1, np.float32)
        inp = GateInput(0, tokens, null, True, 0, cues, _privileged_state(benchmark, bool(getattr(policy, 'privileged', False))))
        t0 = time.perf_counter()
        decision = policy.act(inp)
        rec.gate_s = time.perf_counter() - t0
        rec.proposed = rec.action = int(Binary(decision.action))
        rec.log_prob, rec.probs = decision.log_prob, decision.probs
        rec.signals = dict(cues.signals)
        if rec.action == Binary.SLOW:
            t0 = time.perf_counter()
            trajectory = adapter.run_slow(scene)
            rec.slow_s = time.perf_counter() - t0
        rec.used = Binary(rec.action).name.lower()
        rec.frame_s = time.perf_counter() - t_frame
        if keep_features:
            rec.tokens, rec.mask, rec.buffer_latent, rec.cues = tokens.tokens, tokens.mask, null, cues.vector
        ep.result = benchmark.score(scene, trajectory)
        rec.components = dict(ep.result.components)
    except Exception as exc:
        ep.result = ScoreBreakdown(0.0, {}, True, f"{type(exc).__name__}: {exc}")
    return ep
