"""``NuplanLikeBenchmark``: the closed-loop benchmark protocol over the nuPlan-like world.

Per scene the benchmark first obtains the scene's **expert rollout** (the privileged ``expert`` planner, 150
frames), which (a) is the reference of ``ego_progress_along_expert_route`` and (b) decides acceptance: if
background vehicles collide among themselves within 50 m of the ego (during the warm-up or the 15 s), the scene is
regenerated with the next attempt of its seed. The accepted attempt, the rejection count and the expert's states
are cached on disk, because the expert rollout is the expensive part:

    $ASSCG_CACHE (default ~/.cache/asscg) / nuplan_like / expert / <GENERATOR_VERSION> / <type>_<seed>.npz

(written atomically: a temporary file in the same folder, then ``os.replace``). Delete the folder to recompute.
The cache is keyed by the generator version only, not by the metrics' ``METRIC_VERSION``: a change of scoring
conventions leaves the rollout itself (poses, attempt, rejections) as it was, and the expert log enters the
score only through its centre positions (route and progress reference). Its ``acceleration_xy`` follows the
convention of the code that wrote the file (files written before ``nm-2`` hold a d + v omega n); no metric
reads it.

Episode: ``reset(scenario, seed)`` -> first :class:`Observation`; ``step(plan)`` 150 times; ``score()`` scores
the world's history (the 150 states at planner calls, frames 0..149) against the expert's full log (frames
0..150) in the scene's ``LaneMap`` with the metrics' ``score_states`` (the devkit's conventions, see there).
The world is deterministic given the scene, so ``reset``'s rollout ``seed`` does not change it.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from asscg.core.io import atomic_write_npz
from asscg.core.protocols import Scenario, ScoreBreakdown, ShapingTerms, StepOutcome

from . import episode_file
from .manifests import load_manifest, seeds_split
from .options import NuplanLikeConfig
from .metrics import score_states, shaping_terms
from .paths import cache_root
from .planners.expert import ExpertPlanner
from .world import scenarios as suite
from .world.observation import Observation, PrivilegedState, build_observation, build_privileged
from .world.states import EgoStates
from .world.trajectory import Trajectory, TrajectoryError
from .world.world import N_FRAMES, REJECT_RADIUS_M, NuplanLikeWorld


@dataclass
class ExpertRecord:
    """The accepted attempt of a scene and its expert rollout (EgoStates arrays)."""

    scenario_type: str
    seed: int
    attempt: int
    rejected: int
    exhausted: bool
    ego: Any  # EgoStates
    red_light_violations: int = 0


def _scene_id(scenario_type: str, seed: int) -> str:
    return f"{scenario_type}/{seed}"


class NuplanLikeBenchmark:
    """The ``nuplan_like`` closed-loop benchmark (see the module docstring)."""

    name = "nuplan_like"
    n_frames = N_FRAMES

    def __init__(self, config: NuplanLikeConfig | None = None, **overrides):
        self.config = replace(config or NuplanLikeConfig(), **overrides)
        self.world: NuplanLikeWorld | None = None
        self.scenario: Scenario | None = None
        self._expert_mem: dict[str, ExpertRecord] = {}
        self._counted: set[str] = set()

    # -- scenes ------------------------------------------------------------------------------------------------------
    def scenarios(self, split: str) -> Sequence[Scenario]:
        """Scenes of ``split``: "train" | "val" | "hard20" (manifests), a manifest file path, or "seeds:N"
        (seeds 0..N-1 of every type, no manifest)."""
        if split.startswith("seeds:"):
            return seeds_split(int(split.split(":", 1)[1]), max_per_type=self.config.max_per_type)
        return load_manifest(split, max_per_type=self.config.max_per_type, manifest_dir=self.config.manifest_dir)

    def expert_path(self, scenario_type: str, seed: int) -> Path:
        base = Path(self.config.cache_dir) if self.config.cache_dir else cache_root() / "nuplan_like" / "expert"
        return base / suite.GENERATOR_VERSION / f"{scenario_type}_{int(seed)}.npz"

    def expert_record(self, scenario: Scenario) -> ExpertRecord:
        """The scene's accepted attempt and expert rollout (from the cache, or computed and cached)."""
        stype = suite.check_type(scenario.scenario_type, where=f"scene {scenario.scene_id}")
        key = _scene_id(stype, scenario.seed)
        rec = self._expert_mem.get(key)
        if rec is None and self.config.use_cache:
            rec = self._load(stype, int(scenario.seed))
        if rec is None:
            rec = self._compute_expert(stype, int(scenario.seed))
            if self.config.use_cache:
                self._save(rec)
        self._expert_mem[key] = rec
        if key not in self._counted:
            suite.record_acceptance(stype, rec.rejected)
            self._counted.add(key)
        return rec

    def _compute_expert(self, stype: str, seed: int) -> ExpertRecord:
        rejected = 0
        attempts = self.config.max_attempts if self.config.reject_background_collisions else 1
        for attempt in range(attempts):
            world = NuplanLikeWorld(suite.generate(stype, seed, attempt), _scene_id(stype, seed),
                                    self.config.simulation_frequency)
            planner = ExpertPlanner()
            planner.reset(None)
            while not world.done:
                world.step(planner.plan(build_privileged(world)))
            near = [c for c in world.background_collisions if c["distance_to_ego_m"] < REJECT_RADIUS_M]
            if near and self.config.reject_background_collisions and attempt + 1 < attempts:
                rejected += 1
                continue
            return ExpertRecord(stype, seed, attempt, rejected, bool(near), world.episode_states().ego,
                                len(world.red_light_violations))
        raise RuntimeError("unreachable")

    def _load(self, stype: str, seed: int) -> ExpertRecord | None:
        path = self.expert_path(stype, seed)
        if not path.is_file():
            return None
        with np.load(path, allow_pickle=False) as z:
            if str(z["generator_version"]) != suite.GENERATOR_VERSION:
                return None
            ego = EgoStates(z["time_s"], z["rear_axle_xy"], z["center_xy"], z["heading"], z["velocity_xy"],
                            z["acceleration_xy"], z["yaw_rate"], float(z["length"]), float(z["width"]),
                            float(z["rear_axle_to_center"]))
            return ExpertRecord(stype, seed, int(z["attempt"]), int(z["rejected"]), bool(z["exhausted"]), ego,
                                int(z["red_light_violations"]))

    def _save(self, rec: ExpertRecord) -> None:
        e = rec.ego
        atomic_write_npz(self.expert_path(rec.scenario_type, rec.seed), dict(
            generator_version=np.array(suite.GENERATOR_VERSION), attempt=rec.attempt, rejected=rec.rejected,
            exhausted=rec.exhausted, red_light_violations=rec.red_light_violations, time_s=e.time_s,
            rear_axle_xy=e.rear_axle_xy, center_xy=e.center_xy, heading=e.heading, velocity_xy=e.velocity_xy,
            acceleration_xy=e.acceleration_xy, yaw_rate=e.yaw_rate, length=e.length, width=e.width,
            rear_axle_to_center=e.rear_axle_to_center))

    # -- episode -------------------------------------------------------------------------------------------------------
    def reset(self, scenario: Scenario, seed: int = 0) -> Observation:
        rec = self.expert_record(scenario)
        setup = suite.generate(scenario.scenario_type, int(scenario.seed), rec.attempt)
        self.scenario = scenario
        self.world = NuplanLikeWorld(setup, scenario.scene_id or _scene_id(scenario.scenario_type, scenario.seed),
                                     self.config.simulation_frequency)
        return build_observation(self.world)

    def _require_world(self) -> NuplanLikeWorld:
        if self.world is None:
            raise RuntimeError("nuplan_like: call reset(scenario, seed) before step()/score()")
        return self.world

    def step(self, plan: Any) -> StepOutcome:
        world = self._require_world()
        plan = coerce_plan(plan, world.scene_id)
        world.step(plan)
        snap = world.snapshots[-1]
        components = {"speed": float(snap.ego_speed), "red_light_violations": float(len(world.red_light_violations)),
                      "background_collisions": float(len(world.background_collisions))}
        return StepOutcome(build_observation(world), world.done, components, {"frame": world.frame})

    def fork(self) -> "NuplanLikeBenchmark":
        """An independent copy continuing from the current frame: its own world, the shared expert cache."""
        twin = copy.copy(self)
        twin.world = copy.deepcopy(self.world)
        return twin

    def privileged_state(self) -> PrivilegedState:
        """The oracle view of the current frame (all agents, scripted futures, light phases)."""
        return build_privileged(self._require_world())

    def score(self, episode: Any = None) -> ScoreBreakdown:
        """Score the episode just run (from the states the world recorded)."""
        world = self._require_world()
        if not world.done:
            return ScoreBreakdown(0.0, failed=True,
                                  reason=f"scene {world.scene_id}: episode incomplete ({max(world.frame, 0)}/"
                                         f"{world.n_frames} frames)")
        result = score_states(world.history_states(), world.lane_map(), self.expert_record(self.scenario).ego)
        components = dict(result.components)
        components["red_light_compliance"] = 0.0 if world.red_light_violations else 1.0
        components["background_collisions"] = float(len(world.background_collisions))
        # One value per step, the running value after it: the history's index 0 is before the first step; the
        # state after the last step is not in the history, so the last step's value is the final one.
        per_frame = {k: np.concatenate([v[1:], v[-1:]]) for k, v in result.per_frame.items()}
        return ScoreBreakdown(result.score, components, per_frame=per_frame)

    def save_episode(self, episode_record: Any, out_dir: str | os.PathLike) -> Path:
        """Write the episode just run as ``out_dir/<episode id>.parquet`` (:mod:`.episode_file`; schema in
        ``docs/nuplan_like.md``). Call it in the process that ran the episode, before the next reset."""
        return episode_file.save_episode(self, episode_record, out_dir)

    def shaping(self, components: Sequence[Mapping[str, float]]) -> ShapingTerms:
        return shaping_terms(components)


def coerce_plan(plan: Any, scene_id: str) -> Trajectory:
    """Accept a :class:`Trajectory`, a mapping with ``time_s``/``xy``/``heading``, or a (time_s, xy, heading)
    tuple; anything else (or invalid content) raises :class:`TrajectoryError` naming the scene and the field."""
    if isinstance(plan, Trajectory):
        if plan.scene != scene_id:
            return Trajectory(plan.time_s, plan.xy, plan.heading, scene_id)
        return plan
    if isinstance(plan, Mapping):
        missing = [k for k in ("time_s", "xy", "heading") if k not in plan]
        if missing:
            raise TrajectoryError(f"scene {scene_id}: plan mapping lacks fields {missing}")
        return Trajectory(plan["time_s"], plan["xy"], plan["heading"], scene_id)
    if isinstance(plan, (tuple, list)) and len(plan) == 3:
        return Trajectory(plan[0], plan[1], plan[2], scene_id)
    raise TrajectoryError(f"scene {scene_id}: plan must be a Trajectory (time_s, xy, heading), got "
                          f"{type(plan).__name__}")
