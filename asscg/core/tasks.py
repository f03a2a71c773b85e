"""Picklable episode tasks for the executors, and gate checkpoint helpers.

An ``EpisodeTask`` names everything by plain data (suite name and options, a policy spec, the scenario, the
seed), so the same task gives the same episode in the calling process, a local worker or a Ray worker.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

from .actions import ACTION_SPACES, ActionSpace, action_space
from .checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint
from .gate import GateConfig, GateNetwork
from .policies import LearnedGate, make_policy
from .protocols import Capability, Scenario, Suite
from .records import EpisodeArrays, EpisodeRecord
from .runner import episode_arrays, run_episodes_lockstep
from .runtime import RuntimeConfig
from .sampling import BehaviourConfig
from .stepper import EpisodeStepper, run_stepper
from .suite import make_adapter, make_suite


@dataclass(frozen=True)
class PolicySpec:
    """How to build a gate policy inside a worker.

    Attributes:
        kind: "fixed" (built-in row name, e.g. "every_5"), "extra" (a suite's own policy, e.g. "optimum") or
            "learned" (a gate checkpoint).
        name: row name.
        params: constructor parameters (fixed / extra).
        checkpoint: checkpoint path stem (learned).
        sample: draw from the behaviour policy instead of acting greedily (learned).
        behaviour: behaviour-policy settings as a dict (learned, sample=True).
        allowed_actions: restrict the learned gate's actions (e.g. without DROP).
    """

    kind: str
    name: str
    params: Mapping[str, Any] = field(default_factory=dict)
    checkpoint: str = ""
    sample: bool = False
    behaviour: Mapping[str, Any] = field(default_factory=dict)
    allowed_actions: tuple[int, ...] | None = None


@dataclass(frozen=True)
class SuiteRef:
    """A suite and adapter by plain data: what a worker rebuilds them from (``asscg.core.suite``)."""

    name: str
    options: Mapping[str, Any] = field(default_factory=dict)
    adapter: str | None = None
    adapter_options: Mapping[str, Any] = field(default_factory=dict)

    def suite(self):
        return make_suite(self.name, self.options)

    def adapter_and_privileged(self):
        return make_adapter(self.name, self.options, self.adapter, self.adapter_options)


@dataclass(frozen=True)
class EpisodeTask:
    suite: SuiteRef
    policy: PolicySpec
    scenario: Scenario
    seed: int
    rollout: int
    runtime: Mapping[str, Any] = field(default_factory=dict)
    keep_features: bool = False
    salt: int = 3
    save_episodes: str = ""  # directory for the benchmark's per-frame episode files ("" = off)


@dataclass(frozen=True)
class GroupTask:
    """Several rollouts of one scene with one learned policy, stepped in lockstep (one batched gate call per
    frame). ``seeds[i]`` / ``rollouts[i]`` belong to rollout i; other fields as in ``EpisodeTask``."""

    suite: SuiteRef
    policy: PolicySpec
    scenario: Scenario
    seeds: tuple[int, ...]
    rollouts: tuple[int, ...]
    runtime: Mapping[str, Any] = field(default_factory=dict)
    keep_features: bool = False
    salt: int = 3


# -- gate checkpoints ---------------------------------------------------------------------------------------

def gate_meta(model: GateNetwork, space: ActionSpace | str, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    name = space.name if isinstance(space, ActionSpace) else action_space(space).name
    return {**model.describe(), "action_space": name, "gate_config": model.config_dict(), **(extra or {})}


def save_gate(stem: str | Path, model: GateNetwork, space: ActionSpace | str,
              extra: Mapping[str, Any] | None = None) -> Path:
    """Save a gate with everything needed to rebuild and check it."""
    return save_checkpoint(stem, model, gate_meta(model, space, extra))


def load_gate(stem: str | Path, *, expected: Mapping[str, Any] | None = None) -> tuple[GateNetwork, dict]:
    """Rebuild a gate from its checkpoint; ``expected`` (e.g. sizes and action space of the adapter) must match."""
    meta = read_checkpoint_meta(stem)
    space = meta.get("action_space")
    if space not in ACTION_SPACES:
        raise ValueError(f"checkpoint {stem}: unknown action_space {space!r}")
    cfg = GateConfig(**meta["gate_config"])
    model = GateNetwork(cfg, int(meta["token_dim"]), int(meta["guidance_dim"]), int(meta["cue_dim"]),
                        action_space(space).n)
    load_checkpoint(stem, model, {**model.describe(), "action_space": space, **(expected or {})})
    return model.eval(), meta


@lru_cache(maxsize=16)
def _cached_gate(stem: str) -> GateNetwork:
    return load_gate(stem)[0]


# -- the worker ---------------------------------------------------------------------------------------------

def build_policy(spec: PolicySpec, suite: Suite, salt: int = 3, runtime: RuntimeConfig | None = None):
    """The gate policy a spec names, for the suite's action space (``runtime``: what suite extras may read)."""
    if spec.kind == "fixed":
        params = {**suite.policy_params.get(spec.name, {}), **spec.params}
        return make_policy(spec.name, space=suite.space, **params)
    if spec.kind == "extra":
        if spec.name not in suite.extra_policies:
            raise KeyError(f"suite {suite.name!r} has no policy {spec.name!r}; it has {sorted(suite.extra_policies)}")
        return suite.extra_policies[spec.name](runtime or runtime_of(suite, {}), **spec.params)
    if spec.kind == "learned":
        model = _cached_gate(spec.checkpoint)
        return LearnedGate(model, spec.name, sample=spec.sample, behaviour=BehaviourConfig(**spec.behaviour),
                           allowed_actions=spec.allowed_actions, salt=salt, space=suite.space)
    raise ValueError(f"unknown policy kind {spec.kind!r}; expected fixed, extra or learned")


def _strip(ep: EpisodeRecord) -> None:
    for f in ep.frames:  # the arrays hold the features; keep the record light for pickling
        f.tokens = f.mask = f.buffer_latent = f.cues = None


def runtime_of(suite: Suite, overrides: Mapping[str, Any]) -> RuntimeConfig:
    """The suite's runtime defaults under the run's explicit settings."""
    return RuntimeConfig(**{**suite.runtime_defaults, **overrides})


def _stepper(suite: Suite, benchmark, adapter, policy, task, seed: int, rollout: int) -> EpisodeStepper:
    if policy.privileged:
        suite.require(Capability.PRIVILEGED_STATE, f"the privileged row {policy.name!r}")
    runtime = runtime_of(suite, task.runtime)
    return EpisodeStepper(benchmark, adapter, task.scenario, space=suite.space, policy_name=policy.name, seed=seed,
                          rollout=rollout, runtime=runtime, keep_features=task.keep_features,
                          privileged=policy.privileged, forkable=suite.has(Capability.FORK))


def run_task_here(task: EpisodeTask) -> tuple[EpisodeRecord, Suite]:
    """Run one episode task in this process; returns its record and the suite, whose benchmark still holds the
    episode's world until its next episode (e.g. to draw it)."""
    suite = task.suite.suite()
    adapter, _ = task.suite.adapter_and_privileged()
    policy = build_policy(task.policy, suite, task.salt, runtime_of(suite, task.runtime))
    ep = run_stepper(_stepper(suite, suite.benchmark, adapter, policy, task, task.seed, task.rollout).start(), policy)
    return ep, suite


def run_task(task: EpisodeTask) -> EpisodeRecord | tuple[EpisodeRecord, EpisodeArrays | None]:
    """Run one episode task. With ``keep_features`` returns the record (features stripped) and its arrays."""
    ep, suite = run_task_here(task)
    if task.save_episodes:
        suite.require(Capability.SAVE_EPISODE, "eval.save_episodes")
        suite.benchmark.save_episode(ep, task.save_episodes)  # the world of this process holds the states
    if not task.keep_features:
        return ep
    arrays = episode_arrays(suite.benchmark, ep) if not ep.failed else None
    _strip(ep)
    return ep, arrays


def run_group_task(task: GroupTask) -> list:
    """Run a ``GroupTask``: each rollout gets its own deep copy of the suite's (benchmark, adapter)."""
    import copy

    suite = task.suite.suite()
    adapter, _ = task.suite.adapter_and_privileged()
    if task.policy.kind != "learned":
        raise ValueError("group tasks run a learned gate")
    runtime = runtime_of(suite, task.runtime)
    policy = build_policy(task.policy, suite, task.salt, runtime)
    worlds = [copy.deepcopy((suite.benchmark, adapter)) for _ in task.seeds]
    eps = run_episodes_lockstep(worlds, policy, task.scenario, seeds=task.seeds, rollouts=task.rollouts,
                                space=suite.space, runtime=runtime, keep_features=task.keep_features)
    out = []
    for ep, (bench, _) in zip(eps, worlds):
        if not task.keep_features:
            out.append(ep)
            continue
        arrays = episode_arrays(bench, ep) if not ep.failed else None
        _strip(ep)
        out.append((ep, arrays))
    return out


__all__ = ["PolicySpec", "SuiteRef", "EpisodeTask", "GroupTask", "run_task", "run_task_here", "run_group_task",
           "save_gate",
           "load_gate", "build_policy"]
