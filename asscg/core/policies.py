"""Gate policies behind one protocol (``asscg.core.protocols.GatePolicy``).

Fixed and hand-designed policies (the paper's control rows) plus the learned gate. Each is registered in
``asscg.core.registry.POLICIES``; ``make_policy("every_5")`` builds one from its row name.

Row names: ``always``, ``never``, ``every_K``, ``first_then_cache``, ``random_uniform``, ``random_matched``,
``difficulty``, ``uncertainty``; learned gates are built with ``LearnedGate`` from a trained network. Every row is
written against an :class:`~asscg.core.actions.ActionSpace` (default QCD): ``always`` proposes the costly action
(QUERY, or SLOW one shot), ``never`` the null action (DROP, or FAST), and the rows that reuse guidance between
queries need a space with a reuse action. The per-scene ``oracle`` row is built by the pipeline from the fixed
rows' episodes (``asscg.core.pipeline.evaluate``).
"""

from __future__ import annotations

import hashlib
import re
from typing import Any, Sequence

import numpy as np
import torch

from .config import ConfigError
from .actions import QCD_SPACE, ActionSpace
from .gate_io import GateFrame
from .protocols import Decision, EpisodeContext, GateInput
from .registry import POLICIES
from .sampling import BehaviourConfig, greedy_action, sample_action


def _scene_hash(scene_id: str) -> int:
    """A stable 63-bit hash of the whole scene id (the same in every process, unlike ``hash``)."""
    return int.from_bytes(hashlib.blake2b(scene_id.encode(), digest_size=8).digest(), "little") >> 1


def _seeded_rng(context: EpisodeContext, salt: int) -> np.random.Generator:
    # One stream per (rollout seed, scene, policy kind) so results do not depend on execution order. The whole id
    # is hashed: ids that share a long prefix (navsim_like's TYPE/SEED/T0, synthetic's split-NNNN) get their own
    # stream.
    return np.random.default_rng([int(context.seed) & 0xFFFFFFFF, _scene_hash(context.scenario.scene_id), salt])


class _FixedPolicy:
    """Base of the fixed rows. ``space``: the action space the row proposes in."""

    learned = False
    privileged = False
    space: ActionSpace = QCD_SPACE

    def _between(self) -> int:
        """What a row proposes between its queries: reuse the buffer, or the null action without one."""
        return int(self.space.reuse if self.space.uses_buffer else self.space.null)

    def reset(self, context: EpisodeContext) -> None:
        self.context = context

    def act(self, inp: GateInput) -> Decision:  # pragma: no cover - abstract
        raise NotImplementedError


@POLICIES.register("always")
class AlwaysQuery(_FixedPolicy):
    """The costly action every frame: QUERY (AsyncDriver's default), or SLOW one shot."""

    name = "always"

    def __init__(self, space: ActionSpace = QCD_SPACE):
        self.space = space

    def act(self, inp: GateInput) -> Decision:
        return Decision(int(self.space.costly))


@POLICIES.register("never")
class NeverQuery(_FixedPolicy):
    """The null action every frame: the fast planner alone, no slow call at all (the paper's All-Drop / FAST)."""

    name = "never"

    def __init__(self, space: ActionSpace = QCD_SPACE):
        self.space = space

    def act(self, inp: GateInput) -> Decision:
        return Decision(int(self.space.null))


@POLICIES.register("every_k")
class EveryK(_FixedPolicy):
    """The costly action every ``k`` frames (frames 0, k, 2k, ...), reuse (or the null action) in between."""

    def __init__(self, k: int, space: ActionSpace = QCD_SPACE):
        if int(k) < 1:
            raise ValueError(f"every_k: stride k must be >= 1, got {k}")
        self.k = int(k)
        self.name = f"every_{self.k}"
        self.space = space

    def act(self, inp: GateInput) -> Decision:
        return Decision(int(self.space.costly) if inp.frame % self.k == 0 else self._between())


@POLICIES.register("first_then_cache")
class FirstThenCache(_FixedPolicy):
    """QUERY at frame 0, CACHE ever after (the buffer's maximum reuse age may still force refreshes)."""

    name = "first_then_cache"

    def __init__(self, space: ActionSpace = QCD_SPACE):
        if not space.uses_buffer:
            raise ValueError(f"first_then_cache needs an action space with a reuse action; {space.name!r} has none")
        self.space = space

    def act(self, inp: GateInput) -> Decision:
        return Decision(int(self.space.costly if inp.frame == 0 else self.space.reuse))


@POLICIES.register("random_uniform")
class RandomUniform(_FixedPolicy):
    """Uniformly random actions, seeded per rollout."""

    name = "random_uniform"

    def __init__(self, space: ActionSpace = QCD_SPACE):
        self.space = space

    def reset(self, context: EpisodeContext) -> None:
        super().reset(context)
        self.rng = _seeded_rng(context, 1)

    def act(self, inp: GateInput) -> Decision:
        n = self.space.n
        return Decision(int(self.rng.integers(n)), float(np.log(1.0 / n)), (1 / n,) * n)


@POLICIES.register("random_matched")
class RandomMatched(_FixedPolicy):
    """Random actions drawn i.i.d. with a given action ratio (matched to a learned gate's usage).

    Args:
        ratio: one frequency per action of the space (QCD: QUERY, CACHE, DROP); normalised. Default uniform.
    """

    name = "random_matched"

    def __init__(self, ratio: Sequence[float] | None = None, space: ActionSpace = QCD_SPACE):
        self.space = space
        p = np.full(space.n, 1.0 / space.n) if ratio is None else np.asarray(ratio, dtype=np.float64)
        if p.shape != (space.n,) or np.any(p < 0) or p.sum() <= 0:
            raise ValueError(f"random_matched: ratio must be {space.n} non-negative numbers "
                             f"({', '.join(space.members)}), got {ratio}")
        self.p = p / p.sum()

    def reset(self, context: EpisodeContext) -> None:
        super().reset(context)
        self.rng = _seeded_rng(context, 2)

    def act(self, inp: GateInput) -> Decision:
        a = int(self.rng.choice(self.space.n, p=self.p))
        return Decision(a, float(np.log(self.p[a])), tuple(self.p))


class MissingSignal(ConfigError):
    """A trigger row reads a signal the adapter does not offer: a misconfigured run, not a failed episode."""


class _SignalTrigger(_FixedPolicy):
    signal = ""

    def __init__(self, threshold: float = 0.5, min_interval: int = 1, space: ActionSpace = QCD_SPACE):
        self.space = space
        if int(min_interval) < 1:
            raise ValueError(f"{self.name}: min_interval must be >= 1, got {min_interval}")
        self.threshold = float(threshold)
        self.min_interval = int(min_interval)

    def act(self, inp: GateInput) -> Decision:
        if self.signal not in inp.cues.signals:
            source = inp.cues.source or "the adapter"
            raise MissingSignal(f"policy {self.name!r} needs the signal {self.signal!r}, which {source} does not "
                                f"offer (it offers: {sorted(inp.cues.signals) or 'none'}); switch it on in the "
                                f"adapter's options (benchmark.adapter_options) or drop the row")
        fire = inp.cues.signals[self.signal] >= self.threshold and (inp.buffer_empty or inp.dt >= self.min_interval)
        return Decision(int(self.space.costly) if fire else self._between())


@POLICIES.register("difficulty")
class DifficultyThreshold(_SignalTrigger):
    """The usual hand-designed trigger: QUERY when the adapter's scene-difficulty scalar exceeds a threshold."""

    name = "difficulty"
    signal = "difficulty"


@POLICIES.register("uncertainty")
class UncertaintyTrigger(_SignalTrigger):
    """FASIONAD-style trigger: QUERY when the adapter's fast-planner uncertainty scalar exceeds a threshold."""

    name = "uncertainty"
    signal = "uncertainty"


class LearnedGate:
    """A trained gate network used online with its recurrent step (constant time and memory per frame).

    Args:
        model: a ``GateNetwork``.
        name: row name ("sft", "sft_grpo", ...).
        sample: False = greedy (evaluation); True = the entropy-shaped behaviour policy (data collection).
        behaviour: the behaviour policy's temperature / epsilon schedule.
        allowed_actions: actions the gate may propose (e.g. without DROP for the ablation); default all.
        salt: extra RNG stream id, so different learned rows draw independent samples.
        space: the action space; while the buffer is empty the gate may propose only ``space.first_action``
            (QCD: QUERY) when the space names one.
    """

    learned = True
    privileged = False

    def __init__(self, model: torch.nn.Module, name: str = "learned", *, sample: bool = False,
                 behaviour: BehaviourConfig | None = None, allowed_actions: Sequence[int] | None = None,
                 salt: int = 3, space: ActionSpace = QCD_SPACE):
        self.model = model.eval()
        self.name = name
        self.sample = sample
        self.behaviour = behaviour or BehaviourConfig()
        if int(model.n_actions) != space.n:
            raise ValueError(f"learned gate {name!r} has {model.n_actions} actions; the {space.name!r} space has "
                             f"{space.n}")
        allowed = np.ones(space.n, bool)
        if allowed_actions is not None:
            allowed[:] = False
            allowed[list(allowed_actions)] = True
        self.allowed = allowed
        self.salt = salt
        self.space = space

    def reset(self, context: EpisodeContext) -> None:
        self.reset_batch([context])

    def act(self, inp: GateInput) -> Decision:
        return self.act_batch({0: inp})[0]

    def reset_batch(self, contexts: Sequence[EpisodeContext]) -> None:
        """Start len(contexts) episodes stepped together (``asscg.core.runner.run_episodes_lockstep``)."""
        self.state = self.model.initial_state(len(contexts))
        self.rngs = [_seeded_rng(c, self.salt) for c in contexts]
        self._last: list[GateInput | None] = [None] * len(contexts)

    @torch.inference_mode()
    def act_batch(self, inputs: dict[int, GateInput]) -> dict[int, Decision]:
        """One recurrent step for every episode slot; ``inputs`` holds the slots still running."""
        for slot, inp in inputs.items():
            self._last[slot] = inp
        # Finished slots repeat their last input to keep the batched state aligned; their outputs are unused.
        frame = GateFrame.stack([inp if inp is not None else next(iter(inputs.values())) for inp in self._last])
        logits, _, self.state = self.model.step(frame, self.state)
        logits = logits.double().numpy()
        out = {}
        for slot, inp in inputs.items():
            allowed = self.allowed.copy()
            if inp.buffer_empty and self.space.first_action is not None:
                allowed[:] = False
                allowed[int(self.space.first_action)] = True
            if self.sample:
                s = sample_action(logits[slot], self.behaviour, self.rngs[slot], allowed)
                extras = {"h_norm": s.h_norm, "temperature": s.temperature, "epsilon": s.epsilon}
                out[slot] = Decision(int(s.action), float(s.log_prob), tuple(map(float, s.probs)), extras)
            else:
                out[slot] = Decision(int(greedy_action(logits[slot], allowed)))
        return out


_EVERY_K = re.compile(r"^every_(\d+)$")


def make_policy(name: str, space: ActionSpace = QCD_SPACE, **params: Any):
    """Build a fixed policy for ``space`` from its row name (``"every_10"`` -> ``EveryK(10)``) or a registry
    entry (a registered policy takes ``space`` as a keyword)."""
    match = _EVERY_K.match(name)
    if match:
        return EveryK(int(match.group(1)), space=space)
    return POLICIES.get(name)(space=space, **params)
