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
        forced: why ``action`` differs from ``proposed`` ("" if it does not; "empty_buffer", "max_reuse_age").
        used: the guidance the fast planner actually saw: "fresh", "cache", "drop" (QCD) or the branch name.
        guidance_age: age [frames] of the guidance used (-1 when none was used).
        slow_error: "" or the reason a slow call failed ("timeout", "ValueError: ...") -- the frame fell back.
        slow_pending: True when a QUERY was proposed while an asynchronous query was still in flight.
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
