"""A synthetic closed-loop benchmark with a known optimum, registered from outside the package.

It exercises the whole adapter contract cheaply and proves that the training code works before any driving
world exists. Register it with the alias in ``configs/plugins.yaml`` (``benchmarks: synthetic: ...``) or by
path: ``--benchmark examples/synthetic/benchmark.py:SyntheticSuite``. ``SyntheticSuite`` is a ``SuiteFactory``:
typed options (``SyntheticOptions``) in, a ``Suite`` (benchmark, adapter factory, action space, the privileged
optimum row) out.

The world is a finite-horizon MDP whose state the gate can read (noisily) from the scene tokens:

* A hidden regime ``z_t`` (4-d) drifts slowly and *jumps* to a new random regime with probability ``p_jump``
  per frame. Slow guidance is the regime's latent ``W z`` at query time. Its value to the fast planner decays
  with its age, ``max(0, 1 - age / decay_frames)``, and is 0 once the regime has jumped since the query.
* *Glitches* follow a two-state Markov chain (start ``p_glitch``, stay ``glitch_stay``). A query during a glitch
  returns the latent of a random wrong regime (a hallucination): worth 0 for as long as it stays in the buffer.
* Without guidance (DROP) a frame is worth ``drop_value``. Every change of the guidance the fast planner uses
  (a fresh query, or a switch between guidance and none) costs ``switch_cost`` that frame: replanning is not free.
* The gate sees the regime through a noisy token in the latent space, the glitch through a noisy flag token,
  and distractor tokens (with a random mask); age is its Δt feature.

Score = 100 * mean per-frame value, clipped to [0, 100]. Because the state (buffer age, validity, glitch,
previous use) is finite and its dynamics are known, the Bellman-optimal *expected* score of every scenario type
is computed exactly by backward induction (``expected_optimum``); ``OptimumPolicy`` (privileged: it reads the
true state, never the future) plays that policy, so the ``optimum`` row is the best any causal gate can do.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from asscg.core.actions import QCD, QCD_SPACE
from asscg.core.protocols import (
    BufferedGuidance,
    Capability,
    Decision,
    EpisodeContext,
    GateCues,
    GateInput,
    Guidance,
    Scenario,
    SceneTokens,
    ScoreBreakdown,
    ShapingTerms,
    StepOutcome,
    Suite,
    SuiteKind,
)
from asscg.core.suite import AdapterEntry, SuiteFactory

Z_DIM, G_DIM, TOKEN_DIM, N_TOKENS = 4, 8, 8, 4
GENERATOR_VERSION = 1

# Per-type world parameters: the value of slow guidance and the best fixed stride differ across types.
SCENARIO_TYPES: dict[str, dict[str, float]] = {
    "calm": {"p_jump": 0.02, "decay_frames": 60.0, "p_glitch": 0.010, "drift": 0.004},
    "volatile": {"p_jump": 0.08, "decay_frames": 60.0, "p_glitch": 0.010, "drift": 0.004},
    "glitchy": {"p_jump": 0.04, "decay_frames": 60.0, "p_glitch": 0.050, "drift": 0.004},
    "drifting": {"p_jump": 0.02, "decay_frames": 12.0, "p_glitch": 0.015, "drift": 0.02},
}
SPLIT_OFFSETS = {"train": 100_000, "val": 200_000, "test": 300_000}


@dataclass(frozen=True)
class WorldParams:
    """Shared world constants (per-type parameters are in ``SCENARIO_TYPES``)."""

    n_frames: int = 100
    drop_value: float = 0.5  # per-frame value of the fast planner alone
    glitch_stay: float = 0.85  # probability that a glitch continues to the next frame
    switch_cost: float = 0.12  # per-frame cost of changing the guidance in use
    obs_noise: float = 0.05  # noise of the regime token
    glitch_signal_noise: float = 0.1  # noise of the glitch-indicator token
    slow_work: int = 300  # iterations of the slow planner's deliberation (real compute) [-]


@dataclass(frozen=True)
class SceneProcess:
    """The realised hidden process of one scene (everything exogenous)."""

    z: np.ndarray  # [T, Z] regime
    jump: np.ndarray  # [T] bool, the regime jumped at t (jump[0] is False)
    glitch: np.ndarray  # [T] bool
    wrong_z: np.ndarray  # [T, Z] what a query returns during a glitch
    tokens: np.ndarray  # [T, N, D] observed tokens
    mask: np.ndarray  # [T, N] bool


def _unit(rng: np.random.Generator, n: int = 1) -> np.ndarray:
    v = rng.normal(size=(n, Z_DIM))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * rng.uniform(0.8, 1.2, size=(n, 1))


@dataclass
class SyntheticBenchmark:
    """The closed-loop world. Observations carry the tokens and (for the slow planner only) its view."""

    params: WorldParams = field(default_factory=WorldParams)
    n_train: int = 120
    n_val: int = 40
    n_test: int = 80
    name: str = "synthetic"

    def __post_init__(self):
        self.n_frames = self.params.n_frames
        basis = np.random.default_rng(12345)
        self.W_latent = basis.normal(size=(G_DIM, Z_DIM)) / np.sqrt(Z_DIM)  # slow latent = W z
        # The fast encoder reads the regime in the slow planner's latent space (a shared embedding), plus noise.
        self.W_token = self.W_latent.copy()
        self.pinv_latent = np.linalg.pinv(self.W_latent)
        self._process: SceneProcess | None = None
        self._q_cache: dict[tuple, np.ndarray] = {}

    # -- scenes -------------------------------------------------------------------------------------------
    def scenarios(self, split: str) -> list[Scenario]:
        counts = {"train": self.n_train, "val": self.n_val, "test": self.n_test}
        if split not in counts:
            raise KeyError(f"synthetic: unknown split {split!r}; known: {sorted(counts)}")
        types = list(SCENARIO_TYPES)
        out = []
        for i in range(counts[split]):
            kind = types[i % len(types)]
            seed = SPLIT_OFFSETS[split] + i
            out.append(Scenario(f"{split}-{i:04d}", kind, seed, split, {"generator_version": GENERATOR_VERSION}))
        return out

    def process(self, scenario: Scenario) -> SceneProcess:
        """Generate the scene's hidden process from its seed (pure function of the seed and type)."""
        if scenario.scenario_type not in SCENARIO_TYPES:
            raise KeyError(f"synthetic: unknown scenario type {scenario.scenario_type!r}; "
                           f"known: {sorted(SCENARIO_TYPES)}")
        kp = SCENARIO_TYPES[scenario.scenario_type]
        p, T = self.params, self.params.n_frames
        rng = np.random.default_rng(scenario.seed)
        z = np.zeros((T, Z_DIM))
        z[0] = _unit(rng)[0]
        jumps = rng.random(T) < kp["p_jump"]
        jumps[0] = False
        steps = rng.normal(scale=kp["drift"], size=(T, Z_DIM))
        fresh = _unit(rng, T)
        for t in range(1, T):
            z[t] = fresh[t] if jumps[t] else z[t - 1] + steps[t]
        glitch = np.zeros(T, bool)
        u = rng.random(T)
        glitch[0] = u[0] < kp["p_glitch"]
        for t in range(1, T):
            glitch[t] = u[t] < (p.glitch_stay if glitch[t - 1] else kp["p_glitch"])
        wrong_z = _unit(rng, T)
        tokens = rng.normal(scale=0.3, size=(T, N_TOKENS, TOKEN_DIM))  # distractors
        tokens[:, 0] = z @ self.W_token.T + rng.normal(scale=p.obs_noise, size=(T, TOKEN_DIM))
        tokens[:, 1] = 0.0
        tokens[:, 1, 0] = glitch + rng.normal(scale=p.glitch_signal_noise, size=T)
        tokens[:, 1, 1] = 1.0  # token-type marker
        # Distractors occasionally jump, so a naive "scene changed" trigger has false alarms.
        bursts = rng.random(T) < 0.05
        tokens[bursts, 2:] += rng.normal(scale=1.5, size=(int(bursts.sum()), N_TOKENS - 2, TOKEN_DIM))
        mask = np.ones((T, N_TOKENS), bool)
        mask[:, 2:] = rng.random((T, N_TOKENS - 2)) < 0.7
        return SceneProcess(z, jumps, glitch, wrong_z, tokens.astype(np.float32), mask)

    # -- closed loop ---------------------------------------------------------------------------------------
    def reset(self, scenario: Scenario, seed: int):
        self._scenario = scenario
        self._process = self.process(scenario)
        self._kp = SCENARIO_TYPES[scenario.scenario_type]
        # The world knows every answer the slow planner could give (they are a function of the process), so it
        # can tell which query the fast planner's guidance came from: its age and validity follow.
        self._issued: dict[int, int] = {}
        for w in range(self.n_frames):  # latents are unique while the regime drifts (drift > 0)
            self._issued.setdefault(_latent_key(self.slow_latent(self._process, w)), w)
        self._last_jump = np.maximum.accumulate(np.where(self._process.jump, np.arange(self.n_frames), 0))
        self._t = 0
        self._prev_key: int | None = None
        self._values: list[float] = []
        self._costs: list[float] = []
        self._stale: list[bool] = []
        return self._observe()

    def _observe(self) -> "SyntheticObservation":
        pr, t = self._process, self._t
        slow_view = pr.wrong_z[t] if pr.glitch[t] else pr.z[t]
        prev = None if t == 0 else pr.tokens[t - 1] * pr.mask[t - 1][:, None]
        return SyntheticObservation(t, pr.tokens[t], pr.mask[t], slow_view.astype(np.float32),
                                    self._scenario.scene_id, prev)

    def guidance_value(self, written_at: int, t: int, glitched: bool, jumped: bool) -> float:
        """Per-frame value at t of guidance queried at ``written_at`` (0 if hallucinated or the regime jumped)."""
        if glitched or jumped:
            return 0.0
        return max(0.0, 1.0 - (t - written_at) / self._kp["decay_frames"])

    def step(self, plan: "SyntheticPlan") -> StepOutcome:
        if not isinstance(plan, SyntheticPlan):
            raise TypeError(f"synthetic: plan must be a SyntheticPlan, got {type(plan).__name__}")
        t, pr = self._t, self._process
        if plan.key == -1:
            value = self.params.drop_value
        else:
            w = self._issued.get(plan.key)
            if w is None or w > t:
                raise ValueError(f"synthetic scene {self._scenario.scene_id}: frame {t}: plan uses guidance "
                                 "that the slow planner never issued")
            value = self.guidance_value(w, t, bool(pr.glitch[w]), bool(self._last_jump[t] > w))
        cost = self.params.switch_cost if (t > 0 and plan.key != self._prev_key) else 0.0
        self._prev_key = plan.key
        self._values.append(value)
        self._costs.append(cost)
        self._stale.append(plan.key != -1 and value < self.params.drop_value)
        self._t += 1
        done = self._t >= self.n_frames
        cum = float(np.sum(self._values) - np.sum(self._costs))
        obs = None if done else self._observe()
        return StepOutcome(obs, done, {"cum_value": cum})

    def score(self, episode) -> ScoreBreakdown:
        v, c = np.asarray(self._values), np.asarray(self._costs)
        T = self.n_frames
        net = np.cumsum(v - c)
        score = float(np.clip(100.0 * net[-1] / T, 0.0, 100.0))
        comps = {"value": float(v.mean()), "switch_rate": float((c > 0).mean()),
                 "stale_rate": float(np.mean(self._stale))}
        return ScoreBreakdown(score, comps, per_frame={"cum_value": net})

    def shaping(self, components) -> ShapingTerms:
        cum = np.array([c.get("cum_value", np.nan) for c in components], dtype=np.float64)
        potentials = np.concatenate([[0.0], cum / self.n_frames])
        return ShapingTerms(potentials.astype(np.float32), 0.0)

    def privileged_state(self) -> dict:
        return {"process": self._process, "benchmark": self}

    # -- the exact optimum ---------------------------------------------------------------------------------
    def q_tables(self, scenario_type: str, max_reuse_age: int | None = None) -> np.ndarray:
        """Optimal action values by backward induction over the finite MDP.

        State before frame t's action: buffer age a (0..T; index T = empty), validity ok (1 = clean and no jump
        since the query), u (1 = the previous frame used guidance), g (1 = glitch now). Returns
        ``Q[t, a, ok, u, g, action]`` in per-frame value units (sum over frames, not yet divided by T).
        """
        key = (scenario_type, max_reuse_age)
        if key in self._q_cache:
            return self._q_cache[key]
        p, T = self.params, self.n_frames
        kp = SCENARIO_TYPES[scenario_type]
        pj, pg, stay, c = kp["p_jump"], kp["p_glitch"], p.glitch_stay, p.switch_cost
        EMPTY = T
        ages = np.arange(T + 1)
        v_age = np.clip(1.0 - ages / kp["decay_frames"], 0.0, 1.0)
        v_age[EMPTY] = 0.0
        Q = np.full((T, T + 1, 2, 2, 2, 3), -np.inf)
        V_next = np.zeros((T + 1, 2, 2, 2))  # V_{t+1}[a, ok, u, g]
        held = ages[:EMPTY]  # buffer ages with guidance held (vectorised over them; same arithmetic, same order)
        age_next = np.minimum(held + 1, T - 1)
        reuse = held if max_reuse_age is None else held[held <= max_reuse_age]
        for t in range(T - 1, -1, -1):
            # E over the next frame's glitch (Markov in g) and jump (kills validity) of V_{t+1}.
            def expect(age_next, ok_next: int, u_next: int, g_now: int):
                pg_next = stay if g_now else pg
                total = 0.0
                for g2, pr_g in ((1, pg_next), (0, 1.0 - pg_next)):
                    if ok_next:
                        total = total + pr_g * ((1 - pj) * V_next[age_next, 1, u_next, g2] +
                                                pj * V_next[age_next, 0, u_next, g2])
                    else:
                        total = total + pr_g * V_next[age_next, 0, u_next, g2]
                return total

            for ok in (0, 1):
                for u in (0, 1):
                    for g in (0, 1):
                        switch = c if t > 0 else 0.0
                        nxt = min(1, T)  # age after a query: 1 at the next frame
                        q = (1.0 - g) - switch + expect(nxt, 1 - g, 1, g)
                        Q[t, :EMPTY, ok, u, g, QCD.QUERY] = q
                        if not ok:  # an empty buffer is never valid
                            Q[t, EMPTY, ok, u, g, QCD.QUERY] = q
                        Q[t, reuse, ok, u, g, QCD.CACHE] = (ok * v_age[reuse] - (c if u == 0 and t > 0 else 0.0)
                                                            + expect(age_next[reuse], ok, 1, g))
                        Q[t, :EMPTY, ok, u, g, QCD.DROP] = (p.drop_value - (c if u == 1 and t > 0 else 0.0)
                                                            + expect(age_next, ok, 0, g))
            V_next = Q[t].max(axis=-1)
            V_next[~np.isfinite(V_next)] = 0.0
        self._q_cache[key] = Q
        return Q

    def expected_optimum(self, scenario_type: str, max_reuse_age: int | None = None) -> float:
        """The exact optimal expected score [0-100] of a scenario type (frame 0 is a forced QUERY)."""
        Q = self.q_tables(scenario_type, max_reuse_age)
        pg = SCENARIO_TYPES[scenario_type]["p_glitch"]
        q0 = pg * Q[0, self.n_frames, 0, 0, 1, QCD.QUERY] + (1 - pg) * Q[0, self.n_frames, 0, 0, 0, QCD.QUERY]
        return float(100.0 * q0 / self.n_frames)

    def slow_latent(self, pr: SceneProcess, t: int) -> np.ndarray:
        view = pr.wrong_z[t] if pr.glitch[t] else pr.z[t]
        return slow_latent(self.W_latent, view.astype(np.float32))  # exactly what the observation carries

    def plan(self, latent: np.ndarray | None) -> "SyntheticPlan":
        """The plan of a fast planner that follows ``latent`` (``None``: no guidance, worth ``drop_value``)."""
        if latent is None:
            return SyntheticPlan(None, -1)
        return SyntheticPlan(self.estimate(latent), _latent_key(latent))

    def slow_answer(self, obs: "SyntheticObservation") -> np.ndarray:
        """The slow planner's latent for what it perceives in ``obs`` (wrong during a glitch)."""
        return slow_latent(self.W_latent, obs.slow_view)

    def estimate(self, latent: np.ndarray) -> np.ndarray:
        return self.pinv_latent @ np.asarray(latent, np.float64)


@dataclass(frozen=True)
class SyntheticObservation:
    frame: int
    tokens: np.ndarray
    mask: np.ndarray
    slow_view: np.ndarray  # what the slow planner perceives (wrong during a glitch); the gate never sees it
    scene_id: str
    prev_tokens: np.ndarray | None = None  # the previous frame's masked tokens (None at frame 0)


@dataclass(frozen=True)
class SyntheticPlan:
    estimate: np.ndarray | None  # the fast planner's regime estimate (None without guidance)
    key: int  # identity of the guidance used (-1 for none): a change costs a replanning switch


def slow_latent(W: np.ndarray, view: np.ndarray) -> np.ndarray:
    """The slow planner's guidance latent for what it perceives (shared by the adapter and the world)."""
    return (W @ np.asarray(view, np.float64)).astype(np.float32)


def _latent_key(latent: np.ndarray) -> int:
    return hash(np.asarray(latent, np.float32).tobytes())


class SyntheticAdapter:
    """Fast planner = decode the buffered latent; slow planner = deliberate, then encode its regime view."""

    name = "synthetic"
    token_dim = TOKEN_DIM
    guidance_dim = G_DIM
    cue_dim = 0

    def __init__(self, benchmark: SyntheticBenchmark):
        self.bench = benchmark
        self.pinv_token = np.linalg.pinv(benchmark.W_token)

    def reset(self, scenario: Scenario | None) -> None:
        pass  # the adapter keeps no per-episode state: cues and plans are functions of what they are handed

    def encode(self, obs: SyntheticObservation) -> SceneTokens:
        return SceneTokens(obs.tokens, obs.mask, self.name)

    def cues(self, obs: SyntheticObservation, tokens: SceneTokens, guidance: BufferedGuidance | None) -> GateCues:
        # Hand-designed triggers' inputs: scene change rate (difficulty) and disagreement between the fast
        # planner's own regime reading and the buffered guidance (uncertainty). Both are imperfect: distractor
        # bursts look like change, and a hallucinated guidance keeps the disagreement high.
        x = obs.tokens * obs.mask[:, None]
        difficulty = 0.0 if obs.prev_tokens is None else float(np.abs(x - obs.prev_tokens).mean())
        own = self.pinv_token @ obs.tokens[0].astype(np.float64)
        estimate = None if guidance is None else self.bench.estimate(guidance.latent)
        uncertainty = 1.0 if estimate is None else float(np.linalg.norm(own - estimate))
        return GateCues(signals={"difficulty": difficulty, "uncertainty": uncertainty}, source=self.name)

    def query_slow(self, obs: SyntheticObservation, tokens: SceneTokens) -> Guidance:
        t0 = time.perf_counter()
        # Deliberation: real compute whose cost scales with the budget (a power iteration on a random matrix).
        m = np.random.default_rng(obs.frame).normal(size=(32, 32))
        v = np.ones(32)
        for _ in range(self.bench.params.slow_work):
            v = m @ v
            v /= np.linalg.norm(v)
        latent = self.bench.slow_answer(obs)
        return Guidance(latent, f"regime {np.round(obs.slow_view, 2).tolist()}",
                        time.perf_counter() - t0, self.name)

    def plan_fast(self, obs: SyntheticObservation, tokens: SceneTokens,
                  guidance: BufferedGuidance | None) -> SyntheticPlan:
        return self.bench.plan(None if guidance is None else guidance.latent)


class OptimumPolicy:
    """Privileged, causal oracle: reads the true state (glitch, jumps so far) and plays the Bellman-optimal action.

    It never looks ahead, so its mean score estimates ``SyntheticBenchmark.expected_optimum``.
    """

    name = "optimum"
    learned = False
    privileged = True

    def __init__(self, max_reuse_age: int | None = None):
        self.max_reuse_age = max_reuse_age

    def reset(self, context: EpisodeContext) -> None:
        self._type = context.scenario.scenario_type
        self._Q = None
        self._written = None  # frame of the last write and whether it was clean
        self._used_prev = 0

    def act(self, inp: GateInput) -> Decision:
        bench, pr = inp.privileged["benchmark"], inp.privileged["process"]
        if self._Q is None:
            self._Q = bench.q_tables(self._type, self.max_reuse_age)
        t, T = inp.frame, bench.n_frames
        if self._written is None:
            a, ok = T, 0
        else:
            w, clean = self._written
            a = t - w
            ok = int(clean and not pr.jump[w + 1 : t + 1].any())
        action = int(np.argmax(self._Q[t, a, ok, self._used_prev, int(pr.glitch[t])]))
        if action == QCD.QUERY:
            self._written = (t, not pr.glitch[t])
        self._used_prev = 0 if action == QCD.DROP else 1
        return Decision(action)


@dataclass(frozen=True)
class SyntheticOptions(WorldParams):
    """``benchmark.options`` of the synthetic suite: the world constants plus the scenes per split."""

    n_train: int = 120
    n_val: int = 40
    n_test: int = 80

    def __post_init__(self):
        for name in ("n_train", "n_val", "n_test", "n_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def build_suite(options: SyntheticOptions) -> Suite:
    """The registry entry: benchmark + adapter + the privileged optimum policy."""
    world = WorldParams(**{f.name: getattr(options, f.name) for f in dataclasses.fields(WorldParams)})
    bench = SyntheticBenchmark(world, options.n_train, options.n_val, options.n_test)
    return Suite(
        name="synthetic", kind=SuiteKind.CLOSED_LOOP, space=QCD_SPACE, benchmark=bench,
        make_adapter=lambda: SyntheticAdapter(bench),
        # The optimum plays under the run's reuse-age limit, like every other row.
        extra_policies={"optimum": lambda runtime, **kw: OptimumPolicy(runtime.max_reuse_age, **kw)},
        policy_params={"difficulty": {"threshold": 0.45}, "uncertainty": {"threshold": 0.3}},
        capabilities=frozenset({Capability.PRIVILEGED_STATE}),
    )


def expected_optimum(bench: SyntheticBenchmark, split: str = "test", max_reuse_age: int | None = None) -> float:
    """Exact optimal expected score of a split (mean over its scenes' types)."""
    types = [s.scenario_type for s in bench.scenarios(split)]
    per_type = {t: bench.expected_optimum(t, max_reuse_age) for t in set(types)}
    return float(np.mean([per_type[t] for t in types]))


SyntheticSuite = SuiteFactory("synthetic", SyntheticOptions, build_suite,
                              summary="closed loop, a finite MDP with an exactly computable optimum (examples/synthetic)",
                              test_options={"n_train": 2, "n_val": 2, "n_test": 2, "n_frames": 12, "slow_work": 2})
#: ``ADAPTERS`` entry (alias ``synthetic`` in configs/plugins.yaml): the suite's own adapter, by name.
SyntheticAdapterEntry = AdapterEntry("synthetic", SyntheticAdapter, "decode the buffered regime latent")
