"""A synthetic closed-loop benchmark with a known optimum, registered from outside the package.

It exercises the whole adapter contract cheaply and proves that the training code works before any driving
world exists. Register it with the alias in ``configs/plugins.yaml`` (``benchmarks: synthetic: ...``) or by
path: ``--benchmark examples/synthetic/benchmark.py:SyntheticSuite``.

The world (all of it exogenous: the gate's actions do not change it):

* A hidden regime ``z_t`` (4-d, norm about 1) drifts slowly and jumps to a new random regime with probability
  ``p_jump`` per frame. Slow guidance is the regime's latent ``W z`` at query time, so its value decays as the
  regime drifts and vanishes at a jump.
* In *glitch windows* (start probability ``p_glitch``, 5-12 frames) the slow planner is wrong: a query returns
  the latent of a random other regime (a hallucination), which then sits in the buffer until the next query.
  Glitches are signalled, noisily, in the scene tokens.
* The fast planner decodes the guidance into a regime estimate. A frame earns ``1 - |z - estimate| / delta``
  (clipped to [0, 1]) with guidance and ``drop_value`` without. Every change of the guidance the fast planner
  uses (a fresh query, or a switch between guidance and none) costs ``switch_cost`` that frame: replanning is
  not free (think of the jerk of a new plan).
* The gate sees the regime only through noisy scene tokens (plus distractor tokens and a random token mask).

Score = 100 * mean per-frame value, clipped to [0, 100]. Because the world is exogenous and deterministic per
scene, the best achievable action sequence of each scene is computed exactly by dynamic programming over
(buffer write frame, guidance in use); ``OptimumPolicy`` (privileged) replays it, so the ``optimum`` row is the
exact optimal score of the test scenes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from asscg.core.actions import QCD
from asscg.core.protocols import (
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
)

Z_DIM, G_DIM, TOKEN_DIM, N_TOKENS = 4, 8, 8, 4
GENERATOR_VERSION = 1

# Per-type world parameters: the value of slow guidance and the best fixed stride differ across types.
SCENARIO_TYPES: dict[str, dict[str, float]] = {
    "calm": {"p_jump": 0.02, "drift": 0.004, "p_glitch": 0.010},
    "volatile": {"p_jump": 0.08, "drift": 0.006, "p_glitch": 0.010},
    "glitchy": {"p_jump": 0.04, "drift": 0.004, "p_glitch": 0.050},
    "drifting": {"p_jump": 0.02, "drift": 0.030, "p_glitch": 0.015},
}
SPLIT_OFFSETS = {"train": 100_000, "val": 200_000, "test": 300_000}


@dataclass(frozen=True)
class WorldParams:
    """Shared world constants (per-type parameters are in ``SCENARIO_TYPES``)."""

    n_frames: int = 100
    delta: float = 0.6  # distance at which guidance is worth nothing [regime units]
    drop_value: float = 0.5  # per-frame value of the fast planner alone
    switch_cost: float = 0.12  # per-frame cost of changing the guidance in use
    obs_noise: float = 0.05  # noise of the regime token
    glitch_signal_noise: float = 0.25  # noise of the glitch-indicator token
    slow_work: int = 300  # iterations of the slow planner's deliberation (real compute) [-]


@dataclass(frozen=True)
class SceneProcess:
    """The realised hidden process of one scene (everything exogenous)."""

    z: np.ndarray  # [T, Z] regime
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
        steps = rng.normal(scale=kp["drift"], size=(T, Z_DIM))
        fresh = _unit(rng, T)
        for t in range(1, T):
            z[t] = fresh[t] if jumps[t] else z[t - 1] + steps[t]
        glitch = np.zeros(T, bool)
        starts = rng.random(T) < kp["p_glitch"]
        lengths = rng.integers(5, 13, size=T)
        for t in np.flatnonzero(starts):
            glitch[t : t + lengths[t]] = True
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
        return SceneProcess(z, glitch, wrong_z, tokens.astype(np.float32), mask)

    # -- closed loop ---------------------------------------------------------------------------------------
    def reset(self, scenario: Scenario, seed: int):
        self._scenario = scenario
        self._process = self.process(scenario)
        self._t = 0
        self._prev_key: int | None = None
        self._values: list[float] = []
        self._costs: list[float] = []
        self._stale: list[bool] = []
        return self._observe()

    def _observe(self) -> "SyntheticObservation":
        pr, t = self._process, self._t
        slow_view = pr.wrong_z[t] if pr.glitch[t] else pr.z[t]
        return SyntheticObservation(t, pr.tokens[t], pr.mask[t], slow_view.astype(np.float32),
                                    self._scenario.scene_id)

    def frame_value(self, estimate: np.ndarray | None, t: int) -> float:
        if estimate is None:
            return self.params.drop_value
        err = float(np.linalg.norm(self._process.z[t] - estimate))
        return float(np.clip(1.0 - err / self.params.delta, 0.0, 1.0))

    def step(self, plan: "SyntheticPlan") -> StepOutcome:
        if not isinstance(plan, SyntheticPlan):
            raise TypeError(f"synthetic: plan must be a SyntheticPlan, got {type(plan).__name__}")
        t = self._t
        value = self.frame_value(plan.estimate, t)
        cost = self.params.switch_cost if (t > 0 and plan.key != self._prev_key) else 0.0
        self._prev_key = plan.key
        self._values.append(value)
        self._costs.append(cost)
        self._stale.append(plan.estimate is not None and value < self.params.drop_value)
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
    def optimal_actions(self, scenario: Scenario, max_reuse_age: int | None = None) -> tuple[list[int], float]:
        """Exact best action sequence of a scene and its score, by DP over (write frame w, guidance in use).

        State after frame t: the buffer was written at w (its latent is ``latent(w)``) and the fast planner used
        either that latent (u=1) or nothing (u=0). Returns (actions, score).
        """
        pr = self.process(scenario)
        T, p = self.n_frames, self.params
        est = np.stack([self._estimate(self._slow_latent(pr, w)) for w in range(T)])  # [W, Z]
        err = np.linalg.norm(pr.z[None, :, :] - est[:, None, :], axis=2)  # [W, T]
        val = np.clip(1.0 - err / p.delta, 0.0, 1.0)  # value at t of the guidance written at w
        NEG = -1e9
        V = np.full((T, 2), NEG)  # V[w, u] after the current frame
        V[0, 1] = val[0, 0]
        back = []  # per frame: for each (w, u) the (prev_w, prev_u, action)
        back.append({(0, 1): (None, None, int(QCD.QUERY))})
        for t in range(1, T):
            newV = np.full((T, 2), NEG)
            arg: dict[tuple[int, int], tuple[int, int, int]] = {}
            live = np.argwhere(V > NEG / 2)
            for w, u in live:
                base = V[w, u]
                age_ok = max_reuse_age is None or (t - w) <= max_reuse_age
                # QUERY: new write at t, guidance used, always a switch
                cand = base + val[t, t] - p.switch_cost
                if cand > newV[t, 1]:
                    newV[t, 1], arg[(t, 1)] = cand, (w, u, int(QCD.QUERY))
                if age_ok:
                    cand = base + val[w, t] - (p.switch_cost if u == 0 else 0.0)
                    if cand > newV[w, 1]:
                        newV[w, 1], arg[(w, 1)] = cand, (w, u, int(QCD.CACHE))
                cand = base + p.drop_value - (p.switch_cost if u == 1 else 0.0)
                if cand > newV[w, 0]:
                    newV[w, 0], arg[(w, 0)] = cand, (w, u, int(QCD.DROP))
            V = newV
            back.append(arg)
        w, u = np.unravel_index(np.argmax(V), V.shape)
        best = float(V[w, u])
        actions = []
        for t in range(T - 1, 0, -1):
            pw, pu, a = back[t][(int(w), int(u))]
            actions.append(a)
            w, u = pw, pu
        actions.append(int(QCD.QUERY))
        actions.reverse()
        return actions, float(np.clip(100.0 * best / T, 0.0, 100.0))

    def _slow_latent(self, pr: SceneProcess, t: int) -> np.ndarray:
        view = pr.wrong_z[t] if pr.glitch[t] else pr.z[t]
        return (self.W_latent @ view).astype(np.float32)

    def _estimate(self, latent: np.ndarray) -> np.ndarray:
        return self.pinv_latent @ np.asarray(latent, np.float64)


@dataclass(frozen=True)
class SyntheticObservation:
    frame: int
    tokens: np.ndarray
    mask: np.ndarray
    slow_view: np.ndarray  # what the slow planner perceives (wrong during a glitch); the gate never sees it
    scene_id: str


@dataclass(frozen=True)
class SyntheticPlan:
    estimate: np.ndarray | None  # the fast planner's regime estimate (None without guidance)
    key: int  # identity of the guidance used (-1 for none): a change costs a replanning switch


class SyntheticAdapter:
    """Fast planner = decode the buffered latent; slow planner = deliberate, then encode its regime view."""

    name = "synthetic"
    token_dim = TOKEN_DIM
    guidance_dim = G_DIM
    cue_dim = 0

    def __init__(self, benchmark: SyntheticBenchmark):
        self.bench = benchmark
        self.pinv_token = np.linalg.pinv(benchmark.W_token)
        self.reset(None)

    def reset(self, scenario: Scenario | None) -> None:
        self._prev_tokens: np.ndarray | None = None
        self._last_estimate: np.ndarray | None = None

    def encode(self, obs: SyntheticObservation) -> SceneTokens:
        return SceneTokens(obs.tokens, obs.mask, self.name)

    def cues(self, obs: SyntheticObservation, tokens: SceneTokens) -> GateCues:
        # Hand-designed triggers' inputs: scene change rate (difficulty) and disagreement between the fast
        # planner's own regime reading and the guidance it used last frame (uncertainty). Both are imperfect:
        # distractor bursts look like change, and a hallucinated guidance keeps the disagreement high.
        x = obs.tokens * obs.mask[:, None]
        difficulty = 0.0 if self._prev_tokens is None else float(np.abs(x - self._prev_tokens).mean())
        self._prev_tokens = x
        own = self.pinv_token @ obs.tokens[0].astype(np.float64)
        uncertainty = 1.0 if self._last_estimate is None else float(np.linalg.norm(own - self._last_estimate))
        return GateCues(signals={"difficulty": difficulty, "uncertainty": uncertainty}, source=self.name)

    def query_slow(self, obs: SyntheticObservation, tokens: SceneTokens) -> Guidance:
        t0 = time.perf_counter()
        # Deliberation: real compute whose cost scales with the budget (a power iteration on a random matrix).
        m = np.random.default_rng(obs.frame).normal(size=(32, 32))
        v = np.ones(32)
        for _ in range(self.bench.params.slow_work):
            v = m @ v
            v /= np.linalg.norm(v)
        latent = self.bench.W_latent @ obs.slow_view
        return Guidance(latent.astype(np.float32), f"regime {np.round(obs.slow_view, 2).tolist()}",
                        time.perf_counter() - t0, self.name)

    def plan_fast(self, obs: SyntheticObservation, tokens: SceneTokens, guidance: np.ndarray | None) -> SyntheticPlan:
        if guidance is None:
            return SyntheticPlan(None, -1)
        estimate = self.bench._estimate(guidance)
        self._last_estimate = estimate
        return SyntheticPlan(estimate, hash(np.asarray(guidance, np.float32).tobytes()))


class OptimumPolicy:
    """Privileged oracle: replays the scene's exact DP-optimal action sequence (an upper bound)."""

    name = "optimum"
    learned = False
    privileged = True

    def __init__(self, max_reuse_age: int | None = None):
        self.max_reuse_age = max_reuse_age

    def reset(self, context: EpisodeContext) -> None:
        self._scenario = context.scenario
        self._actions: list[int] | None = None

    def act(self, inp: GateInput) -> Decision:
        if self._actions is None:
            bench = inp.privileged["benchmark"]
            self._actions, _ = bench.optimal_actions(self._scenario, self.max_reuse_age)
        return Decision(self._actions[inp.frame])


class SyntheticSuite:
    """The registry entry: benchmark + adapter + the privileged optimum policy."""

    kind = "closed_loop"

    def __init__(self, n_train: int = 120, n_val: int = 40, n_test: int = 80, **world):
        self.name = "synthetic"
        self.benchmark = SyntheticBenchmark(WorldParams(**world), n_train, n_val, n_test)
        self.adapter = SyntheticAdapter(self.benchmark)
        self.extra_policies = {"optimum": OptimumPolicy}
        self.policy_params = {"difficulty": {"threshold": 0.45}, "uncertainty": {"threshold": 0.3}}
        self.runtime_defaults: dict = {}
