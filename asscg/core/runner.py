"""Episode drivers over the one frame step (``asscg.core.stepper``): one episode, or several in lock-step.

``run_episode`` drives one :class:`~asscg.core.stepper.EpisodeStepper` with a gate policy;
``run_episodes_lockstep`` drives several rollouts of one scene with one batched gate call per frame.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

from .actions import QCD_SPACE, ActionSpace
from .protocols import ClosedLoopAdapter, ClosedLoopBenchmark, GateInput, Scenario
from .records import EpisodeArrays, EpisodeRecord
from .runtime import RuntimeConfig
from .stepper import EpisodeStepper, episode_id, run_stepper

__all__ = ["run_episode", "run_episodes_lockstep", "episode_arrays", "episode_id", "EpisodeStepper"]


def run_episode(
    benchmark: ClosedLoopBenchmark,
    adapter: ClosedLoopAdapter,
    policy: Any,
    scenario: Scenario,
    *,
    space: ActionSpace = QCD_SPACE,
    seed: int = 0,
    rollout: int = 0,
    runtime: RuntimeConfig = RuntimeConfig(),
    keep_features: bool = False,
    forkable: bool = False,
) -> EpisodeRecord:
    """Run one episode of ``scenario`` with a gate ``policy``.

    Args:
        space: the gate's action space.
        seed: the rollout seed (behaviour sampling and any stochastic policy draw from it).
        rollout: rollout index, part of the episode id.
        runtime: slow execution mode, delays, timeout and maximum reuse age [frames].
        keep_features: keep the gate's inputs per frame (needed to log training data).
    """
    stepper = EpisodeStepper(benchmark, adapter, scenario, space=space, policy_name=policy.name, seed=seed,
                             rollout=rollout, runtime=runtime, keep_features=keep_features,
                             privileged=policy.privileged, forkable=forkable)
    return run_stepper(stepper.start(), policy)


def run_episodes_lockstep(
    worlds: Sequence[tuple[ClosedLoopBenchmark, ClosedLoopAdapter]],
    policy: Any,
    scenario: Scenario,
    *,
    seeds: Sequence[int],
    rollouts: Sequence[int],
    space: ActionSpace = QCD_SPACE,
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
    steppers = [EpisodeStepper(b, a, scenario, space=space, policy_name=policy.name, seed=s, rollout=r,
                               runtime=runtime, keep_features=keep_features, privileged=policy.privileged).start()
                for (b, a), s, r in zip(worlds, seeds, rollouts)]
    try:
        policy.reset_batch([st.context for st in steppers])
    except Exception as exc:
        for st in steppers:
            st.fail(f"{type(exc).__name__}: {exc}")
    pending: dict[int, GateInput] = {}
    for i, st in enumerate(steppers):
        if (inp := st.observe()) is not None:
            pending[i] = inp
    while pending:
        try:
            t0 = time.perf_counter()
            decisions = policy.act_batch(pending)
            gate_s = (time.perf_counter() - t0) / len(pending)  # the batched call's cost, shared
        except Exception as exc:
            for i in pending:
                steppers[i].fail(f"{type(exc).__name__}: {exc}")
            break
        for i in list(pending):
            steppers[i].apply(decisions[i], gate_s)
            if (inp := steppers[i].observe()) is not None:
                pending[i] = inp
            else:
                del pending[i]
    return [st.finish() for st in steppers]


def episode_arrays(benchmark: ClosedLoopBenchmark, ep: EpisodeRecord) -> EpisodeArrays:
    """Pack an episode run with ``keep_features=True`` with its reward-shaping terms."""
    shaping = benchmark.shaping([f.components for f in ep.frames])
    return EpisodeArrays.from_record(ep, shaping.potentials, shaping.terminal)
