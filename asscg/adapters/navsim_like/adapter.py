"""The one-shot benchmark (scenes, PDMS against the scene's PDM-Closed) and the fast-slow adapter."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from asscg.core.protocols import Decision, GateCues, Scenario, SceneTokens, ScoreBreakdown

from .camera import CameraConfig, Renderer
from .models import POSE_SCALE, to_tensor
from .pdms import score_proposals, scene_lane_map
from .planners import constant_velocity, pdm_closed
from .scene import HISTORY_IDX, Scene
from .simulate import check_poses
from .store import SceneStore
from .train_branch import branch_inputs, load_branch, status_vector

STATUS_DIM = 8
TRAJ_DIM = 24
CONSISTENCY_DIM = 1


class NavsimLikeBenchmark:
    """``scenes(split)`` from the store; ``score(scene, poses)`` = PDMS with PDM-Closed as EP reference."""

    name = "navsim_like"

    def __init__(self, store: SceneStore | None = None):
        self.store = store or SceneStore()
        self._scenes: dict[str, Scene] = {}
        self._ref: dict[str, tuple] = {}
        self.current: Scene | None = None
        self.branch_scores: dict[str, tuple[float, float]] = {}  # privileged: (fast, slow) PDMS per scene

    def scenes(self, split: str) -> list[Scenario]:
        loaded = self.store.load(split)
        self._scenes.update(loaded)
        return [Scenario(s.scene_id, s.scenario_type, s.seed, split, {"t0_frame": s.t0_frame}) for s in loaded.values()]

    def load(self, scenario: Scenario) -> Scene:
        self.current = self._scenes[scenario.scene_id]
        return self.current

    def reference(self, scene: Scene):
        """(lane map, PDM-Closed poses) of a scene, computed once."""
        if scene.scene_id not in self._ref:
            lm = scene_lane_map(scene)
            self._ref[scene.scene_id] = (lm, pdm_closed(scene, lm))
        return self._ref[scene.scene_id]

    def score_many(self, scene: Scene, poses) -> np.ndarray:
        """PDMS [N] of several trajectories, each normalised against PDM-Closed only (as NAVSIM scores one
        prediction per run), simulated in one batch."""
        poses = check_poses(poses, where=f"scene {scene.scene_id}: trajectory")
        lm, ref = self.reference(scene)
        out = []
        for p in poses:
            out.append(score_proposals(scene, np.stack([ref, p]), lm))
        return out

    def score(self, scene: Scene, trajectory) -> ScoreBreakdown:
        res = self.score_many(scene, trajectory)[0]
        return ScoreBreakdown(float(res.score[1]), res.row(1))

    def privileged_state(self):
        """The oracle's view: this scene's precomputed (fast, slow) PDMS."""
        return self.branch_scores[self.current.scene_id]


class NavsimAdapter:
    """Fast and slow branches on rendered cameras. ``run_fast`` returns the gate's inputs: the fast ViT tokens and
    cues = [fast poses / scale (24), ego status (8)(, consistency (1))]; the gate encodes the first 24 (the
    trajectory) with its learned 256-d MLP (``gate.GATE_CONFIG.cue_mlp_dim``).

    The consistency cue is ``log1p`` of the mean distance [m] between the fast plan and the fast branch's own plan
    from the previous 2 Hz history frame (0.5 s earlier, same ego status), compared at the 7 shared times: a plan
    that jumps between two frames 0.5 s apart is one the fast branch is unsure of. It costs one more fast pass
    (part of the fast side's measured latency). Off by default (cues of 32): measured, it did not help the gate
    (docs/navsim_like.md); ``Preset.consistency_cue`` turns it on for a run, and evaluation follows the trained
    gate's cue size (``consistency_of_gate``).
    """

    name = "navsim_like"

    def __init__(self, models_dir: str | Path, consistency: bool = False):
        self.fast = load_branch(Path(models_dir) / "fast", "fast")
        self.slow = load_branch(Path(models_dir) / "slow", "slow")
        self.token_dim = self.fast.cfg.embed
        self.consistency = bool(consistency)
        self.r_fast = Renderer(CameraConfig(self.fast.cfg.img_w, self.fast.cfg.img_h))
        self.r_slow = Renderer(CameraConfig(self.slow.cfg.img_w, self.slow.cfg.img_h))

    @property
    def cue_dim(self) -> int:
        return TRAJ_DIM + STATUS_DIM + CONSISTENCY_DIM * self.consistency

    @torch.inference_mode()
    def _run(self, model, renderer, scene):
        images, status = branch_inputs(scene, model.cfg, renderer)
        poses, tokens = model(to_tensor(images)[None], torch.from_numpy(status)[None])
        return poses[0].double().numpy(), tokens[0].numpy()

    @torch.inference_mode()
    def plan_consistency(self, scene: Scene, poses: np.ndarray) -> float:
        """Mean distance [m] between ``poses`` (the fast plan at t0) and the fast plan from the history frame
        0.5 s earlier, moved into the t0 frame; pose k + 1 of the earlier plan and pose k of the current one
        describe the same time."""
        if self.fast.cfg.frames != 1:
            raise ValueError("navsim_like: the consistency cue needs a single-frame fast branch")
        status = status_vector(scene, self.fast.cfg)
        image = self.r_fast.render(scene, HISTORY_IDX[-2])[None]
        prev = self.fast(to_tensor(image)[None], torch.from_numpy(status)[None])[0][0].double().numpy()
        x, y, h = (float(v) for v in scene.ego_history[-2])  # the ego pose 0.5 s before t0, in the t0 frame
        c, s = np.cos(h), np.sin(h)
        prev_xy = np.stack([x + c * prev[:, 0] - s * prev[:, 1], y + s * prev[:, 0] + c * prev[:, 1]], -1)
        return float(np.linalg.norm(prev_xy[1:] - np.asarray(poses)[:-1, :2], axis=1).mean())

    def run_fast(self, scene: Scene):
        poses, tokens = self._run(self.fast, self.r_fast, scene)
        parts = [(poses / POSE_SCALE.numpy()).reshape(-1), scene.ego_status()]
        if self.consistency:
            parts.append([np.log1p(self.plan_consistency(scene, poses))])
        cues = np.concatenate(parts).astype(np.float32)
        return poses, SceneTokens(tokens, np.ones(len(tokens), bool), self.name), GateCues(cues, {}, self.name)

    def run_slow(self, scene: Scene):
        return self._run(self.slow, self.r_slow, scene)[0]


def consistency_of_gate(meta: dict) -> bool:
    """Whether a gate checkpoint (its metadata) was trained with the consistency cue, read from its cue size."""
    cue_dim = int(meta["cue_dim"])
    if cue_dim not in (TRAJ_DIM + STATUS_DIM, TRAJ_DIM + STATUS_DIM + CONSISTENCY_DIM):
        raise ValueError(f"navsim_like: gate cue_dim {cue_dim} fits neither cue layout "
                         f"({TRAJ_DIM + STATUS_DIM} or {TRAJ_DIM + STATUS_DIM + CONSISTENCY_DIM})")
    return cue_dim == TRAJ_DIM + STATUS_DIM + CONSISTENCY_DIM


class PlannerAdapter:
    """A reference planner as the 'fast branch' (no slow branch): rows pdm_closed / constant_velocity."""

    def __init__(self, name: str, benchmark: NavsimLikeBenchmark):
        self.name, self.bench = name, benchmark
        self.token_dim, self.cue_dim = 1, 0

    def run_fast(self, scene: Scene):
        poses = self.bench.reference(scene)[1] if self.name == "pdm_closed" else constant_velocity(scene)
        return poses, SceneTokens(np.zeros((1, 1)), np.ones(1, bool), self.name), GateCues()

    def run_slow(self, scene: Scene):
        raise RuntimeError(f"{self.name} has no slow branch")


class FixedBranch:
    """Always FAST or always SLOW."""

    learned, privileged = False, False

    def __init__(self, name: str, action: int):
        self.name, self.action = name, action

    def reset(self, context) -> None:
        pass

    def act(self, inp) -> Decision:
        return Decision(self.action)


class RandomMatched:
    """SLOW with probability ``ratio`` (the learned gate's slow usage), seeded per scene."""

    learned, privileged = False, False

    def __init__(self, ratio: float, seed: int = 0):
        self.name, self.ratio, self.seed = "random_matched", float(ratio), seed

    def reset(self, context) -> None:
        self.rng = np.random.default_rng([self.seed, abs(hash(context.scenario.scene_id)) % (2 ** 31)])

    def act(self, inp) -> Decision:
        return Decision(int(self.rng.random() < self.ratio))


class Oracle:
    """Per-scene better branch (FAST on ties: it is cheaper). Privileged: reads both branches' PDMS."""

    learned, privileged = False, True
    name = "oracle"

    def reset(self, context) -> None:
        pass

    def act(self, inp) -> Decision:
        fast, slow = inp.privileged
        return Decision(int(slow > fast))


def timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return out, time.perf_counter() - t0
