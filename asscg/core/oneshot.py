"""One-shot suites on the one pipeline: a scene is an episode of one frame.

A one-shot benchmark scores one trajectory per scene; its adapter has a fast branch that always runs (it feeds
the gate) and a slow branch that runs only when the gate picks it. :class:`OneShotEpisodes` and
:class:`OneShotEpisodeAdapter` present such a pair through the closed-loop contract, with the binary space
(FAST = the null action, SLOW = the costly one, no buffer between scenes):

* ``encode(scene)`` runs the fast branch; its trajectory and cues ride in ``SceneTokens.payload``;
* ``query_slow(scene, tokens)`` runs the slow branch; its trajectory is the ``Guidance.payload``;
* ``plan_fast(scene, tokens, guidance)`` returns the slow trajectory when given one, else the fast one;
* ``step(trajectory)`` ends the episode; ``score(episode)`` is the benchmark's ``score(scene, trajectory)``.

Latency is then counted as in the closed loop: the fast branch is ``encode_s``, the slow branch ``slow_s``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from .protocols import (BufferedGuidance, GateCues, Guidance, OneShotAdapter, OneShotBenchmark, Scenario,
                        SceneTokens, ScoreBreakdown, ShapingTerms, StepOutcome)


class OneShotEpisodes:
    """A ``OneShotBenchmark`` as a ``ClosedLoopBenchmark`` of one-frame episodes.

    The episode's running component ``score`` (after its single frame) carries the scene score, so reward
    shaping settles exactly the score (potentials 0, terminal = score / 100).
    """

    n_frames = 1

    def __init__(self, benchmark: OneShotBenchmark):
        self.inner = benchmark
        self.name = benchmark.name
        self._scene: Any = None
        self._trajectory: Any = None

    def scenarios(self, split: str) -> Sequence[Scenario]:
        return self.inner.scenes(split)

    def reset(self, scenario: Scenario, seed: int) -> Any:
        self._scene, self._trajectory = self.inner.load(scenario), None
        return self._scene

    def step(self, plan: Any) -> StepOutcome:
        self._trajectory = plan
        return StepOutcome(self._scene, True)

    def score(self, episode: Any) -> ScoreBreakdown:
        res = self.inner.score(self._scene, self._trajectory)
        return ScoreBreakdown(res.score, res.components, res.failed, res.reason,
                              {**res.per_frame, "score": np.array([res.score])})

    def shaping(self, components) -> ShapingTerms:
        score = float(components[-1].get("score", 0.0)) if components else 0.0
        return ShapingTerms(np.zeros(len(components) + 1, np.float32), score / 100.0)

    def privileged_state(self) -> Any:
        """The inner benchmark's privileged view (suites declare ``Capability.PRIVILEGED_STATE`` only when the
        inner benchmark has one)."""
        return self.inner.privileged_state()


class OneShotEpisodeAdapter:
    """A ``OneShotAdapter`` through the closed-loop adapter contract (guidance latent of size 0)."""

    guidance_dim = 0

    def __init__(self, adapter: OneShotAdapter):
        self.inner = adapter
        self.name = adapter.name
        self.token_dim = adapter.token_dim
        self.cue_dim = adapter.cue_dim

    def reset(self, scenario: Scenario) -> None:
        pass

    def encode(self, scene: Any) -> SceneTokens:
        trajectory, tokens, cues = self.inner.run_fast(scene)
        return SceneTokens(tokens.tokens, tokens.mask, tokens.source or self.name, payload=(trajectory, cues))

    def cues(self, scene: Any, tokens: SceneTokens, guidance: BufferedGuidance | None) -> GateCues:
        return tokens.payload[1]

    def query_slow(self, scene: Any, tokens: SceneTokens) -> Guidance:
        return Guidance(np.zeros(0, np.float32), source=self.name, payload=self.inner.run_slow(scene))

    def plan_fast(self, scene: Any, tokens: SceneTokens, guidance: BufferedGuidance | None) -> Any:
        return tokens.payload[0] if guidance is None else guidance.payload
