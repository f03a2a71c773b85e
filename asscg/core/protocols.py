"""The adapter contract: what the gate library assumes of a fast-slow planner and its benchmark.

The gate only assumes a fast branch, an optional slow branch and a cached guidance representation. Everything
that crosses the boundary between an adapter and the core is a frozen dataclass that validates itself in
``__post_init__`` and names the offending adapter and field in its error.

Closed loop (``ClosedLoopBenchmark`` + ``ClosedLoopAdapter``), per frame t (``asscg.core.stepper``):

1. ``tokens = adapter.encode(obs)`` -- the fast planner's encoder output, shared by the gate and the fast decoder;
2. ``cues = adapter.cues(obs, tokens, buffered)`` -- optional extra gate inputs and scalar signals;
3. the gate proposes an action; the guidance buffer resolves it with the action space's rules;
4. on the costly action only: ``guidance = adapter.query_slow(obs, tokens)`` (expensive);
5. ``plan = adapter.plan_fast(obs, tokens, buffered_or_None)`` -- ``None`` is the null vector (DROP);
6. ``outcome = benchmark.step(plan)``; after the last frame ``benchmark.score(episode)``.

One shot (``OneShotBenchmark`` + ``OneShotAdapter``), per scene: the fast branch always runs (it feeds the
gate); the slow branch runs only when the gate picks it; the chosen trajectory is scored once. The core runs a
one-shot pair as an episode of one frame (``asscg.core.oneshot``), so one pipeline serves both.

A :class:`Suite` bundles a benchmark with its action space, its default adapter, reference planners, extra
policies, runtime defaults, an optional *prepare* stage and the :class:`Capability` values it declares.

Latency is measured in one place, the runner, with ``time.perf_counter``, including failed calls.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Callable, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from .actions import ActionSpace


class ContractError(ValueError):
    """An adapter or benchmark returned an object that breaks the contract."""


def _check_array(value: Any, *, name: str, source: str, ndim: int, dtype=np.float32, finite: bool = True) -> np.ndarray:
    where = f"{source or 'adapter'}: {name}"
    try:
        arr = np.asarray(value)
    except Exception as exc:  # pragma: no cover - defensive
        raise ContractError(f"{where} is not array-like ({exc})") from None
    if arr.ndim != ndim:
        raise ContractError(f"{where} must have {ndim} dimensions, got shape {arr.shape}")
    if dtype is bool:
        if arr.dtype != np.bool_:
            raise ContractError(f"{where} must be boolean, got dtype {arr.dtype}")
    else:
        if not np.issubdtype(arr.dtype, np.number):
            raise ContractError(f"{where} must be numeric, got dtype {arr.dtype}")
        arr = arr.astype(dtype, copy=False)
        if finite and not np.all(np.isfinite(arr)):
            raise ContractError(f"{where} contains NaN or inf")
    return arr


@dataclass(frozen=True)
class Scenario:
    """One evaluable scene.

    Attributes:
        scene_id: stable identifier, unique within a benchmark.
        scenario_type: the scene's category (per-type tables group by it).
        seed: generator seed [int].
        split: the split it was listed in.
        meta: free-form, JSON-serialisable extras (e.g. generator version).
    """

    scene_id: str
    scenario_type: str
    seed: int
    split: str = ""
    meta: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SceneTokens:
    """The fast planner's encoder output at one frame.

    Attributes:
        tokens: [N, D] float32 token features.
        mask: [N] bool, True where a token is valid. At least one token must be valid.
        source: adapter name, used in error messages.
        payload: the encoder's own intermediate results (opaque to the core), handed back to ``cues`` and
            ``plan_fast`` with the tokens, so the adapter keeps no hidden per-frame state between the calls.
    """

    tokens: np.ndarray
    mask: np.ndarray
    source: str = ""
    payload: Any = None

    def __post_init__(self):
        tokens = _check_array(self.tokens, name="SceneTokens.tokens", source=self.source, ndim=2)
        mask = _check_array(self.mask, name="SceneTokens.mask", source=self.source, ndim=1, dtype=bool)
        if mask.shape[0] != tokens.shape[0]:
            raise ContractError(
                f"{self.source or 'adapter'}: SceneTokens.mask has {mask.shape[0]} entries for {tokens.shape[0]} tokens"
            )
        if not mask.any():
            raise ContractError(f"{self.source or 'adapter'}: SceneTokens.mask has no valid token")
        object.__setattr__(self, "tokens", tokens)
        object.__setattr__(self, "mask", mask)


@dataclass(frozen=True)
class Guidance:
    """What one slow-planner query returns.

    Attributes:
        latent: [G] float32 guidance latent (fixed size per adapter).
        intent: optional human-readable intent ("keep lane, slow to 5 m/s"); recorded per frame.
        compute_s: the slow planner's own measured compute time [s] (the runner measures wall time separately);
            recorded per frame.
        source: adapter name, used in error messages.
        payload: the adapter's own decision object (opaque to the core); it travels with the latent through the
            buffer and comes back in :class:`BufferedGuidance`, so an adapter never has to rebuild it.
    """

    latent: np.ndarray
    intent: str = ""
    compute_s: float = 0.0
    source: str = ""
    payload: Any = None

    def __post_init__(self):
        latent = _check_array(self.latent, name="Guidance.latent", source=self.source, ndim=1)
        object.__setattr__(self, "latent", latent)
        if not np.isfinite(self.compute_s) or self.compute_s < 0:
            raise ContractError(f"{self.source or 'adapter'}: Guidance.compute_s must be finite and >= 0")


@dataclass(frozen=True)
class BufferedGuidance:
    """Guidance as the fast planner receives it from the buffer: the :class:`Guidance` of one query, with where
    it came from. ``plan_fast`` gets this or ``None`` (the null vector: DROP, or no guidance yet).

    Attributes:
        latent: [G] the guidance latent.
        issued_at: frame the query was issued at (when the guidance described the scene).
        age: frames since ``issued_at`` at the frame of use (0 = fresh).
        payload: the adapter's own object from ``Guidance.payload``.
        intent: the readable intent from ``Guidance.intent``.
    """

    latent: np.ndarray
    issued_at: int
    age: int
    payload: Any = None
    intent: str = ""

    @property
    def fresh(self) -> bool:
        return self.age == 0


@dataclass(frozen=True)
class GateCues:
    """Adapter-provided extra gate inputs.

    Attributes:
        vector: [C] float32 cue vector appended to the gate's features (size 0 when the adapter has none).
        signals: named scalars for hand-designed policies, e.g. ``"difficulty"`` and ``"uncertainty"``.
    """

    vector: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.float32))
    signals: Mapping[str, float] = field(default_factory=dict)
    source: str = ""

    def __post_init__(self):
        vec = _check_array(self.vector, name="GateCues.vector", source=self.source, ndim=1)
        object.__setattr__(self, "vector", vec)
        for key, value in self.signals.items():
            if not np.isfinite(value):
                raise ContractError(f"{self.source or 'adapter'}: GateCues.signals[{key!r}] is not finite")


@dataclass(frozen=True)
class StepOutcome:
    """Result of advancing a closed-loop world by one frame.

    Attributes:
        observation: what planners see at the next frame (adapter-specific, frozen).
        done: True after the last frame.
        components: running per-frame metric values (the RL reward shaping reads these).
        info: free-form extras.
    """

    observation: Any
    done: bool
    components: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ScoreBreakdown:
    """A scene's score on the benchmark's 0-100 scale (higher is better) with its components.

    Attributes:
        score: the scene score in [0, 100].
        components: episode-level metric values (e.g. ``{"ttc": 1.0, "ep": 0.83, ...}``).
        failed: True when the episode could not be completed; it scores 0 and still counts in means.
        reason: why it failed.
        per_frame: optional running per-frame metric values, name -> [T] array (value of the metric over the
            frames up to t). Benchmarks that compute them at scoring time return them here; the runner copies
            them into the frame records, where reward shaping reads them.
    """

    score: float
    components: Mapping[str, float] = field(default_factory=dict)
    failed: bool = False
    reason: str = ""
    per_frame: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        if not np.isfinite(self.score) or not (-1e-6 <= self.score <= 100 + 1e-6):
            raise ContractError(f"ScoreBreakdown.score must lie in [0, 100], got {self.score}")


@dataclass(frozen=True)
class ShapingTerms:
    """Inputs of potential-based reward shaping for one episode (see ``asscg.core.rewards``).

    Attributes:
        potentials: [T+1] potential Phi_t before each frame and after the last one, in score units / 100.
        terminal: settlement added to the last step's reward (score units / 100).
    """

    potentials: np.ndarray
    terminal: float = 0.0

    def __post_init__(self):
        object.__setattr__(
            self, "potentials", _check_array(self.potentials, name="ShapingTerms.potentials", source="", ndim=1)
        )


@dataclass(frozen=True)
class GateInput:
    """Everything a gate policy may read at one frame.

    Attributes:
        frame: frame index t (0-based).
        tokens: the frame's scene tokens.
        buffer_latent: [G] the buffer's latent b_ref before this frame's action (the null vector when empty).
        buffer_empty: True before the first successful write.
        dt: frames since the last QUERY that wrote the buffer (0 when empty).
        cues: adapter cues.
        privileged: benchmark-internal state, passed only to policies with ``privileged = True``.
    """

    frame: int
    tokens: SceneTokens
    buffer_latent: np.ndarray
    buffer_empty: bool
    dt: int
    cues: GateCues
    privileged: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Decision:
    """A gate policy's choice, with the sampling record RL needs.

    Attributes:
        action: proposed action id in the policy's action space.
        log_prob: log-probability of ``action`` under the distribution it was drawn from (behaviour policy).
        probs: the full distribution it was drawn from.
        extras: e.g. ``h_norm``, ``temperature``, ``epsilon`` of the behaviour policy.
    """

    action: int
    log_prob: float = 0.0
    probs: tuple[float, ...] = ()
    extras: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class EpisodeContext:
    """What a policy learns at ``reset``: the scene, the rollout seed and the episode length [frames]."""

    scenario: Scenario
    seed: int
    n_frames: int


@runtime_checkable
class GatePolicy(Protocol):
    """A gate: reset once per episode, then one ``act`` per frame.

    Attributes:
        name: row name in result tables.
        learned: True for trained gates.
        privileged: True if the policy reads ``GateInput.privileged`` (an oracle); such rows are upper bounds.
    """

    name: str
    learned: bool
    privileged: bool

    def reset(self, context: EpisodeContext) -> None: ...

    def act(self, inp: GateInput) -> Decision: ...


@runtime_checkable
class ClosedLoopAdapter(Protocol):
    """A fast-slow planner for a closed-loop benchmark.

    Attributes:
        name: registry name, used in error messages.
        token_dim: D of ``SceneTokens.tokens``.
        guidance_dim: G of ``Guidance.latent``.
        cue_dim: C of ``GateCues.vector`` (0 if none).
    """

    name: str
    token_dim: int
    guidance_dim: int
    cue_dim: int

    def reset(self, scenario: Scenario) -> None:
        """Clear per-episode state (histories, caches)."""

    def encode(self, observation: Any) -> SceneTokens:
        """The fast planner's encoder; runs once per frame and is shared by the gate and the fast decoder."""

    def cues(self, observation: Any, tokens: SceneTokens, guidance: BufferedGuidance | None) -> GateCues:
        """Extra gate inputs at this frame, before the gate decides: a pure function of the observation, this
        frame's tokens and the guidance now in the buffer (``None`` when empty)."""

    def query_slow(self, observation: Any, tokens: SceneTokens) -> Guidance:
        """Run the slow planner. Expensive: called only on QUERY frames."""

    def plan_fast(self, observation: Any, tokens: SceneTokens, guidance: BufferedGuidance | None) -> Any:
        """Run the fast decoder with the buffered guidance, or ``None`` for the null vector (DROP)."""


@runtime_checkable
class ClosedLoopBenchmark(Protocol):
    """A closed-loop world with its scenes and score.

    Attributes:
        name: registry name.
        n_frames: frames per episode.
    """

    name: str
    n_frames: int

    def scenarios(self, split: str) -> Sequence[Scenario]:
        """The scenes of a split, in a stable order."""

    def reset(self, scenario: Scenario, seed: int) -> Any:
        """Start an episode; returns the first observation."""

    def step(self, plan: Any) -> StepOutcome:
        """Advance one frame under the fast planner's plan."""

    def score(self, episode: "Any") -> ScoreBreakdown:
        """Score the episode just run (the benchmark may use the states it recorded itself)."""

    def shaping(self, components: Sequence[Mapping[str, float]]) -> ShapingTerms:
        """Potentials and terminal settlement for reward shaping, from the per-frame components."""


@runtime_checkable
class OneShotAdapter(Protocol):
    """A fast branch and a slow branch that each produce one trajectory per scene."""

    name: str
    token_dim: int
    cue_dim: int

    def run_fast(self, scene: Any) -> tuple[Any, SceneTokens, GateCues]:
        """Run the fast branch: (trajectory, tokens for the gate, cues such as a trajectory embedding)."""

    def run_slow(self, scene: Any) -> Any:
        """Run the slow branch (only when the gate picks it)."""


@runtime_checkable
class OneShotBenchmark(Protocol):
    name: str

    def scenes(self, split: str) -> Sequence[Scenario]: ...

    def load(self, scenario: Scenario) -> Any: ...

    def score(self, scene: Any, trajectory: Any) -> ScoreBreakdown: ...


@runtime_checkable
class PrivilegedWorld(Protocol):
    """Capability ``PRIVILEGED_STATE``: the benchmark exposes its internal state to privileged (oracle) rows."""

    def privileged_state(self) -> Any: ...


@runtime_checkable
class Forkable(Protocol):
    """Capability ``FORK``: ``fork()`` returns an independent copy that continues from the same state (the
    benchmark's world, the adapter's per-episode state), for re-simulation from any frame."""

    def fork(self) -> Any: ...


@runtime_checkable
class EpisodeExporter(Protocol):
    """Capability ``SAVE_EPISODE``: the benchmark writes the episode it just ran (per-frame states) to a folder."""

    def save_episode(self, episode: Any, out_dir: str) -> Any: ...


class Capability(str, Enum):
    """What a suite declares it can do beyond the contract (checked by the contract tests, never probed)."""

    PRIVILEGED_STATE = "privileged_state"  # benchmark is a PrivilegedWorld
    FORK = "fork"  # benchmark and default adapter are Forkable
    SAVE_EPISODE = "save_episode"  # benchmark is an EpisodeExporter


class SuiteKind(str, Enum):
    CLOSED_LOOP = "closed_loop"
    ONE_SHOT = "one_shot"


@dataclass(frozen=True)
class SuiteSplits:
    """Default split names: training (SFT labels, behaviour rollouts), validation, and the test split."""

    train: str = "train"
    val: str = "val"
    test: str = "test"


@dataclass(frozen=True)
class Suite:
    """What an evaluation needs of one benchmark; built by a :class:`asscg.core.suite.SuiteFactory`.

    Attributes:
        name: the registry name.
        kind: closed loop or one shot (informational: the core reads ``space``; a one-shot suite's benchmark is
            already wrapped as one-frame episodes, ``asscg.core.oneshot``).
        space: the gate's action space.
        benchmark: a ``ClosedLoopBenchmark``.
        make_adapter: ``(**adapter_options) -> adapter``, the suite's own fast-slow adapter.
        planners: reference planner name -> ``() -> (adapter, privileged)`` (run alone with the ``never`` row).
        extra_policies: row name -> policy factory ``(runtime: RuntimeConfig, **params) -> GatePolicy``, e.g. a
            privileged optimum (it may read the runtime's reuse age).
        policy_params: row name -> default parameters of core rows (e.g. thresholds of a trigger, calibrated to
            the adapter's signal scale).
        runtime_defaults: keyword defaults for ``RuntimeConfig`` (e.g. ``max_reuse_age``).
        capabilities: what the benchmark and default adapter can do beyond the contract.
        prepare: optional stage run first in a run folder, ``prepare(out_dir: Path) -> adapter options`` (e.g.
            train the one-shot branches and return where they are); it must skip work already done. The options
            it returns are merged under ``benchmark.adapter_options`` and recorded in the run's config.
        splits: default split names.
        assets: optional ``(adapter options) -> {name: identity}`` of the files the suite's own adapter loads
            under those options (e.g. a weights file's sha256). A run records it with the benchmark section, so a
            folder made with weights since replaced under the same name is refused rather than resumed.
    """

    name: str
    kind: SuiteKind
    space: ActionSpace
    benchmark: Any
    make_adapter: Callable[..., Any]
    planners: Mapping[str, Callable[[], tuple[Any, bool]]] = field(default_factory=dict)
    extra_policies: Mapping[str, Callable[..., Any]] = field(default_factory=dict)
    policy_params: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    runtime_defaults: Mapping[str, Any] = field(default_factory=dict)
    capabilities: frozenset = frozenset()
    prepare: Callable[[Any], None] | None = None
    splits: SuiteSplits = SuiteSplits()
    assets: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None

    def __post_init__(self):
        if not isinstance(self.space, ActionSpace):
            raise ContractError(f"suite {self.name!r}: space must be an ActionSpace, got {self.space!r}")
        caps = frozenset(Capability(c) for c in self.capabilities)
        object.__setattr__(self, "capabilities", caps)
        object.__setattr__(self, "kind", SuiteKind(self.kind))

    def has(self, capability: Capability) -> bool:
        return capability in self.capabilities

    def require(self, capability: Capability, why: str) -> None:
        """Raise a ContractError naming the suite when it does not declare ``capability``."""
        if capability not in self.capabilities:
            raise ContractError(f"{why} needs suite {self.name!r} to declare the {capability.value!r} capability; "
                                f"it declares: {sorted(c.value for c in self.capabilities) or 'none'}")
