"""Per-frame and per-episode records produced by the runner.

They are what evaluation aggregates, what rollout logs store (``asscg.core.data``) and what training reads.
Times are wall-clock seconds measured with ``time.perf_counter`` by the runner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .protocols import ScoreBreakdown


@dataclass
class FrameRecord:
    """One frame of an episode.

    Attributes:
        frame: frame index t.
        proposed: the gate's proposed action id.
        action: the applied action id after the buffer's rules (QUERY/CACHE/DROP, or FAST/SLOW one-shot).
        forced: why ``action`` differs from ``proposed`` ("" if it does not; "empty_buffer", "max_reuse_age",
            "slow_pending").
        used: the guidance the fast planner actually saw: "fresh", "cache" or "drop" (one shot: "fresh" = the slow
            branch's output, "drop" = the fast branch alone).
        guidance_age: age [frames] of the guidance used (-1 when none was used).
        slow_error: "" or the reason a slow call failed ("timeout", "ValueError: ...") -- the frame fell back.
        slow_pending: True when a query was wanted while an asynchronous one was still in flight (none was issued:
            ``action`` is the fallback, ``forced`` is "slow_pending").
        intent, slow_compute_s: ``Guidance.intent`` and ``Guidance.compute_s`` [s] of the guidance that landed in
            this frame ("" / 0 when none did).
        guidance_lag: frames from the query to this frame for the guidance that landed in it (0 when synchronous;
            -1 when none landed).
        log_prob, probs, h_norm, temperature, epsilon: behaviour-policy record (0 / empty for fixed policies).
        encode_s, gate_s, slow_s, fast_s, step_s: measured times [s] of encoder, gate, slow call, fast decoder,
            world step. ``frame_s`` is the control loop's wall time for the frame (what a deployment waits).
        components: the benchmark's running metric values after this frame.
        tokens, mask, buffer_latent, dt, cues: the gate's inputs at this frame (kept only when logging features).
        signals: the adapter's scalar signals at this frame.
    """

    frame: int
    proposed: int
    action: int
    forced: str = ""
    used: str = ""
    guidance_age: int = -1
    slow_error: str = ""
    slow_pending: bool = False
    intent: str = ""
    slow_compute_s: float = 0.0
    guidance_lag: int = -1
    log_prob: float = 0.0
    probs: tuple[float, ...] = ()
    h_norm: float = 0.0
    temperature: float = 1.0
    epsilon: float = 0.0
    encode_s: float = 0.0
    gate_s: float = 0.0
    slow_s: float = 0.0
    fast_s: float = 0.0
    step_s: float = 0.0
    frame_s: float = 0.0
    components: Mapping[str, float] = field(default_factory=dict)
    signals: Mapping[str, float] = field(default_factory=dict)
    tokens: np.ndarray | None = None
    mask: np.ndarray | None = None
    buffer_latent: np.ndarray | None = None
    dt: int = 0
    cues: np.ndarray | None = None


@dataclass
class EpisodeRecord:
    """One episode (closed loop) or one scene (one shot).

    Attributes:
        episode_id: unique id, ``f"{scene_id}/{policy}/{rollout}"`` by convention.
        scene_id, scenario_type, split: the scene.
        policy: the gate policy's row name.
        rollout: rollout index (behaviour sampling uses a different seed per rollout).
        seed: the rollout seed.
        frames: per-frame records.
        result: the benchmark's score; ``failed`` episodes score 0 and carry their reason.
        meta: free-form extras (slow mode, delays, ...).
    """

    episode_id: str
    scene_id: str
    scenario_type: str
    split: str
    policy: str
    rollout: int
    seed: int
    frames: list[FrameRecord] = field(default_factory=list)
    result: ScoreBreakdown = field(default_factory=lambda: ScoreBreakdown(0.0, {}, True, "not run"))
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def score(self) -> float:
        return float(self.result.score)

    @property
    def failed(self) -> bool:
        return bool(self.result.failed)


@dataclass
class EpisodeArrays:
    """An episode as dense arrays: the form rollout logs store and training reads.

    Shapes use T frames, N tokens, D token features, G guidance latent, C cue features.

    Attributes:
        tokens: [T, N, D] float32 scene tokens (stored as float16 on disk).
        mask: [T, N] bool valid-token mask.
        buffer: [T, G] float32 buffer latent b_ref before each frame's action.
        dt: [T] int32 frames since the last buffer write (0 when empty).
        cues: [T, C] float32 adapter cues.
        action: [T] int64 applied actions.
        proposed: [T] int64 the gate's proposed actions (what the behaviour policy sampled).
        forced: [T] bool, True where the buffer's rules overrode the proposal (excluded from losses).
        log_prob: [T] float32 behaviour log-probability of ``proposed``.
        h_norm, temperature, epsilon: [T] float32 behaviour-policy record.
        components: name -> [T] float32 running metric values.
        potentials: [T+1] float32 shaping potentials Phi_t; ``terminal`` the settlement (score / 100 units).
        score: the episode's benchmark score [0-100]; ``failed`` and ``score_components`` as in the result.
        slow_compute_s: [T] float32 the slow planner's own compute time [s] of the guidance that landed at each
            frame (``Guidance.compute_s``; 0 where none did). None is read as zeros.
        intent: [T] the readable intent of the guidance that landed at each frame ("" where none did).
    """

    episode_id: str
    scene_id: str
    scenario_type: str
    split: str
    policy: str
    rollout: int
    seed: int
    score: float
    failed: bool
    tokens: np.ndarray
    mask: np.ndarray
    buffer: np.ndarray
    dt: np.ndarray
    cues: np.ndarray
    action: np.ndarray
    proposed: np.ndarray
    forced: np.ndarray
    log_prob: np.ndarray
    h_norm: np.ndarray
    temperature: np.ndarray
    epsilon: np.ndarray
    components: dict[str, np.ndarray] = field(default_factory=dict)
    potentials: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=np.float32))
    terminal: float = 0.0
    score_components: dict[str, float] = field(default_factory=dict)
    slow_compute_s: np.ndarray | None = None
    intent: tuple[str, ...] = ()

    def __post_init__(self):
        T = int(self.action.shape[0])
        if self.slow_compute_s is None:
            self.slow_compute_s = np.zeros(T, np.float32)
        if not self.intent:
            self.intent = ("",) * T
        self.intent = tuple(str(i) for i in self.intent)

    @property
    def n_frames(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def from_record(cls, ep: EpisodeRecord, potentials: np.ndarray | None = None, terminal: float = 0.0):
        """Pack an ``EpisodeRecord`` whose frames kept their gate features (``keep_features=True``)."""
        frames = ep.frames
        if not frames:
            raise ValueError(f"episode {ep.episode_id} has no frames")
        if frames[0].tokens is None:
            raise ValueError(f"episode {ep.episode_id} was run without keep_features; no gate inputs to pack")
        names = sorted({k for f in frames for k in f.components})
        comps = {k: np.array([f.components.get(k, np.nan) for f in frames], dtype=np.float32) for k in names}
        cue_dim = 0 if frames[0].cues is None else int(np.asarray(frames[0].cues).shape[0])
        return cls(
            episode_id=ep.episode_id,
            scene_id=ep.scene_id,
            scenario_type=ep.scenario_type,
            split=ep.split,
            policy=ep.policy,
            rollout=ep.rollout,
            seed=ep.seed,
            score=float(ep.result.score),
            failed=bool(ep.result.failed),
            tokens=np.stack([f.tokens for f in frames]).astype(np.float32),
            mask=np.stack([f.mask for f in frames]).astype(bool),
            buffer=np.stack([f.buffer_latent for f in frames]).astype(np.float32),
            dt=np.array([f.dt for f in frames], dtype=np.int32),
            cues=np.stack([f.cues if f.cues is not None else np.zeros(0, np.float32) for f in frames])
            .astype(np.float32)
            .reshape(len(frames), cue_dim),
            action=np.array([f.action for f in frames], dtype=np.int64),
            proposed=np.array([f.proposed for f in frames], dtype=np.int64),
            forced=np.array([bool(f.forced) for f in frames], dtype=bool),
            log_prob=np.array([f.log_prob for f in frames], dtype=np.float32),
            h_norm=np.array([f.h_norm for f in frames], dtype=np.float32),
            temperature=np.array([f.temperature for f in frames], dtype=np.float32),
            epsilon=np.array([f.epsilon for f in frames], dtype=np.float32),
            components=comps,
            potentials=np.zeros(len(frames) + 1, np.float32) if potentials is None else np.asarray(potentials, np.float32),
            terminal=float(terminal),
            score_components=dict(ep.result.components),
            slow_compute_s=np.array([f.slow_compute_s for f in frames], dtype=np.float32),
            intent=tuple(f.intent for f in frames),
        )
