"""Picklable episode tasks for the executors, and gate checkpoint helpers.

An ``EpisodeTask`` names everything by plain data (suite name and options, a policy spec, the scenario, the
seed), so the same task gives the same episode in the calling process, a local worker or a Ray worker.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

from .actions import ACTION_SPACES, action_space
from .checkpoint import load_checkpoint, read_checkpoint_meta, save_checkpoint
from .gate import GateConfig, GateNetwork
from .policies import LearnedGate, make_policy
from .protocols import Scenario
from .records import EpisodeArrays, EpisodeRecord
from .runner import episode_arrays, run_episode, run_episodes_lockstep, run_scene
from .runtime import RuntimeConfig
from .sampling import BehaviourConfig
from .suite import make_suite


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
class EpisodeTask:
    suite: str
    suite_options: Mapping[str, Any]
    adapter: str | None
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

    suite: str
    suite_options: Mapping[str, Any]
    adapter: str | None
    policy: PolicySpec
    scenario: Scenario
    seeds: tuple[int, ...]
    rollouts: tuple[int, ...]
    runtime: Mapping[str, Any] = field(default_factory=dict)
    keep_features: bool = False
    salt: int = 3


# -- gate checkpoints ---------------------------------------------------------------------------------------

def gate_meta(model: GateNetwork, space: str, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    return {**model.describe(), "action_space": space, "gate_config": model.config_dict(), **(extra or {})}


def save_gate(stem: str | Path, model: GateNetwork, space: str, extra: Mapping[str, Any] | None = None) -> Path:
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
                        len(action_space(space)))
    load_checkpoint(stem, model, {**model.describe(), "action_space": space, **(expected or {})})
    return model.eval(), meta


@lru_cache(maxsize=16)
def _cached_gate(stem: str) -> GateNetwork:
    return load_gate(stem)[0]


# -- the worker ---------------------------------------------------------------------------------------------

def build_policy(spec: PolicySpec, suite: Any, salt: int = 3):
    if spec.kind == "fixed":
        params = {**suite.policy_params.get(spec.name, {}), **spec.params}
        return make_policy(spec.name, **params)
    if spec.kind == "extra":
        if spec.name not in suite.extra_policies:
            raise KeyError(f"suite {suite.name!r} has no policy {spec.name!r}; it has {sorted(suite.extra_policies)}")
        return suite.extra_policies[spec.name](**spec.params)
    if spec.kind == "learned":
        model = _cached_gate(spec.checkpoint)
        gate = LearnedGate(model, spec.name, sample=spec.sample, behaviour=BehaviourConfig(**spec.behaviour),
                           allowed_actions=spec.allowed_actions, salt=salt,
                           force_query_on_empty=getattr(suite, "kind", "closed_loop") == "closed_loop")
        return gate
    raise ValueError(f"unknown policy kind {spec.kind!r}; expected fixed, extra or learned")


def run_task(task: EpisodeTask) -> EpisodeRecord | tuple[EpisodeRecord, EpisodeArrays]:
    """Run one episode task. With ``keep_features`` returns the record (features stripped) and its arrays."""
    suite = make_suite(task.suite, task.suite_options, task.adapter)
    policy = build_policy(task.policy, suite, task.salt)
    if getattr(suite, "kind", "closed_loop") == "one_shot":
        ep = run_scene(suite.benchmark, suite.adapter, policy, task.scenario, seed=task.seed, rollout=task.rollout,
                       keep_features=task.keep_features)
        arrays = EpisodeArrays.from_record(ep, potentials=[0.0, ep.score / 100.0]) if task.keep_features else None
    else:
        runtime = RuntimeConfig(**{**suite.runtime_defaults, **task.runtime})
        ep = run_episode(suite.benchmark, suite.adapter, policy, task.scenario, seed=task.seed,
                         rollout=task.rollout, runtime=runtime, keep_features=task.keep_features)
        if task.save_episodes:
            if not hasattr(suite.benchmark, "save_episode"):
                raise ValueError(f"benchmark {task.suite!r} cannot save episodes (no save_episode method)")
            suite.benchmark.save_episode(ep, task.save_episodes)  # the world of this process holds the states
        arrays = episode_arrays(suite.benchmark, ep) if task.keep_features and not ep.failed else None
    if not task.keep_features:
        return ep
    for f in ep.frames:  # the arrays hold the features; keep the record light for pickling
        f.tokens = f.mask = f.buffer_latent = f.cues = None
    return ep, arrays


def run_group_task(task: GroupTask) -> list:
    """Run a ``GroupTask``: each rollout gets its own deep copy of the suite's (benchmark, adapter)."""
    import copy

    suite = make_suite(task.suite, task.suite_options, task.adapter)
    if task.policy.kind != "learned" or getattr(suite, "kind", "closed_loop") != "closed_loop":
        raise ValueError("group tasks run a learned gate on a closed-loop suite")
    policy = build_policy(task.policy, suite, task.salt)
    runtime = RuntimeConfig(**{**suite.runtime_defaults, **task.runtime})
    worlds = [copy.deepcopy((suite.benchmark, suite.adapter)) for _ in task.seeds]
    eps = run_episodes_lockstep(worlds, policy, task.scenario, seeds=task.seeds, rollouts=task.rollouts,
                                runtime=runtime, keep_features=task.keep_features)
    out = []
    for ep, (bench, _) in zip(eps, worlds):
        if not task.keep_features:
            out.append(ep)
            continue
        arrays = episode_arrays(bench, ep) if not ep.failed else None
        for f in ep.frames:
            f.tokens = f.mask = f.buffer_latent = f.cues = None
        out.append((ep, arrays))
    return out


__all__ = ["PolicySpec", "EpisodeTask", "GroupTask", "run_task", "run_group_task", "save_gate", "load_gate",
           "build_policy"]
