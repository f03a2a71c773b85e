"""The one-shot benchmark (scenes, PDMS against the scene's PDM-Closed) and the fast-slow adapter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from asscg.core.protocols import GateCues, Scenario, SceneTokens, ScoreBreakdown

from .camera import CameraConfig, Renderer
from .models import POSE_SCALE, to_tensor
from .pdms import score_proposals, scene_lane_map
from .planners import pdm_closed
from .scene import HISTORY_IDX, Scene
from .simulate import check_poses
from .store import SceneStore
from .train_branch import load_branch, load_slow_branch, run_branch, status_vector

STATUS_DIM = 8
TRAJ_DIM = 24
CONSISTENCY_DIM = 1


class NavsimLikeBenchmark:
    """The one-shot benchmark (``OneShotBenchmark``): ``scenes(split)`` from the store, ``load(scenario)``,
    ``score(scene, poses)`` = PDMS with PDM-Closed as the EP reference.

    It keeps no per-episode state, only caches of deterministic results: the loaded scenes, each scene's lane map
    and PDM-Closed poses, and the score of each (scene, trajectory) already scored (a trajectory is scored once per
    process however many rollouts produce it; scoring is not part of any latency column). A copy shares the caches
    (``copy.deepcopy`` returns the benchmark itself: the core copies the world per lock-step rollout).
    """

    name = "navsim_like"

    def __init__(self, store: SceneStore | None = None):
        self.store = store or SceneStore()
        self._scenes: dict[str, Scene] = {}
        self._splits: dict[str, list[Scenario]] = {}
        self._ref: dict[str, tuple] = {}
        self._scores: dict[tuple[str, bytes], ScoreBreakdown] = {}

    def __deepcopy__(self, memo) -> "NavsimLikeBenchmark":
        return self

    def scenes(self, split: str) -> list[Scenario]:
        if split not in self._splits:
            loaded = self.store.load(split)
            self._scenes.update(loaded)
            self._splits[split] = [Scenario(s.scene_id, s.scenario_type, s.seed, split, {"t0_frame": s.t0_frame})
                                   for s in loaded.values()]
        return list(self._splits[split])

    def load(self, scenario: Scenario) -> Scene:
        if scenario.scene_id not in self._scenes and scenario.split:
            self.scenes(scenario.split)  # a worker process loads a split on its first scene
        try:
            return self._scenes[scenario.scene_id]
        except KeyError:
            raise KeyError(f"navsim_like: scene {scenario.scene_id!r} is not in split {scenario.split!r}") from None

    def reference(self, scene: Scene):
        """(lane map, PDM-Closed poses) of a scene, computed once."""
        if scene.scene_id not in self._ref:
            lm = scene_lane_map(scene)
            self._ref[scene.scene_id] = (lm, pdm_closed(scene, lm))
        return self._ref[scene.scene_id]

    def score_many(self, scene: Scene, poses) -> list:
        """PDMS results of several trajectories, each normalised against PDM-Closed only (as NAVSIM scores one
        prediction per run)."""
        poses = check_poses(poses, where=f"scene {scene.scene_id}: trajectory")
        lm, ref = self.reference(scene)
        return [score_proposals(scene, np.stack([ref, p]), lm) for p in poses]

    def score(self, scene: Scene, trajectory) -> ScoreBreakdown:
        poses = check_poses(trajectory, where=f"scene {scene.scene_id}: trajectory")
        key = (scene.scene_id, np.ascontiguousarray(poses, dtype=np.float64).tobytes())
        if key not in self._scores:
            res = self.score_many(scene, poses)[0]
            self._scores[key] = ScoreBreakdown(float(res.score[1]), res.row(1))
        cached = self._scores[key]
        return ScoreBreakdown(cached.score, dict(cached.components))


class NavsimAdapter:
    """Fast and slow branches on rendered cameras. ``run_fast`` returns the gate's inputs: the fast ViT tokens and
    cues = [fast poses / scale (24), ego status (8)(, consistency (1))]; the gate encodes the first 24 (the
    trajectory) with its learned 256-d MLP (``gate.GATE_CONFIG.cue_mlp_dim``).

    The consistency cue is ``log1p`` of the mean distance [m] between the fast plan and the fast branch's own plan
    from the previous 2 Hz history frame (0.5 s earlier, same ego status), compared at the 7 shared times: a plan
    that jumps between two frames 0.5 s apart is one the fast branch is unsure of. It costs one more fast pass
    (part of the fast side's measured latency). Off by default (cues of 32): measured, it did not help the gate
    (docs/navsim_like.md); ``benchmark.options.consistency_cue`` turns it on for a run (the core refuses a gate
    checkpoint whose cue size does not match the adapter's).

    The branches are stateless at inference, so a copy shares them (``copy.deepcopy`` returns the adapter itself).
    """

    name = "navsim_like"

    def __init__(self, models_dir: str | Path, consistency: bool = False):
        self.fast = load_branch(Path(models_dir) / "fast", "fast")
        self.slow = load_slow_branch(Path(models_dir) / "slow")  # the kind its checkpoint declares
        self.token_dim = self.fast.cfg.embed
        self.consistency = bool(consistency)
        self.r_fast = Renderer(CameraConfig(self.fast.cfg.img_w, self.fast.cfg.img_h))

    def __deepcopy__(self, memo) -> "NavsimAdapter":
        return self

    @property
    def cue_dim(self) -> int:
        return TRAJ_DIM + STATUS_DIM + CONSISTENCY_DIM * self.consistency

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
        poses, tokens = run_branch(self.fast, self.r_fast, scene)
        parts = [(poses / POSE_SCALE.numpy()).reshape(-1), scene.ego_status()]
        if self.consistency:
            parts.append([np.log1p(self.plan_consistency(scene, poses))])
        cues = np.concatenate(parts).astype(np.float32)
        return poses, SceneTokens(tokens, np.ones(len(tokens), bool), self.name), GateCues(cues, {}, self.name)

    def run_slow(self, scene: Scene):
        return self.slow.plan(scene)


class PlannerBranch:
    """A reference planner as a ``OneShotAdapter``: its trajectory is the 'fast branch'; it has no slow branch.
    The rows ``pdm_closed`` (privileged: the map and the agents' current tracks), ``constant_velocity`` and
    ``expert_log`` (privileged: the logged future) run it alone with the ``never`` row."""

    token_dim, cue_dim = 1, 0

    def __init__(self, name: str, plan):
        self.name, self.plan = name, plan

    def __deepcopy__(self, memo) -> "PlannerBranch":
        return self  # stateless

    def run_fast(self, scene: Scene):
        return self.plan(scene), SceneTokens(np.zeros((1, 1), np.float32), np.ones(1, bool), self.name), \
            GateCues(source=self.name)

    def run_slow(self, scene: Scene):
        raise RuntimeError(f"navsim_like: the planner {self.name!r} has no slow branch")
