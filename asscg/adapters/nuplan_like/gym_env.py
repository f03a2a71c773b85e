"""The nuPlan-like world as a ``gymnasium.Env``: ``asscg/NuplanLike-v0``.

* **Action** ``Box(48,)``: 16 poses (x forward, y left [m], heading [rad]) in the ego's current rear-axle frame
  at t = 0.5, 1.0, ..., 8.0 s, flattened; the current pose is prepended at t = 0 and the tracker interpolates.
* **Observation** ``Box(OBS_DIM,)`` float32: ego (speed, lon accel, yaw rate, steering, speed limit), the
  10 nearest agents in the ego frame (x, y, cos dh, sin dh, vx, vy, length, width, is_pedestrian, valid), 20
  route points ahead in the ego frame (every 5 m), and the next signal (green/yellow/red one-hot, distance).
* **Reward**: 0 during the episode and ``score / 100`` at the last frame (150 frames; then ``terminated``).
* ``reset(seed=s, options={"scenario_type": T})`` builds scene (T, s); without a type, types cycle with the seed.

``score_with_expert=True`` measures progress against the cached expert rollout (the benchmark's score); with
False the progress ratio is 1 (fast: no expert rollout, attempt 0 of the seed).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from asscg.core.protocols import Scenario

from .benchmark import NuplanLikeBenchmark
from .metrics import score_states
from .world.observation import build_observation
from .world.scenarios import SCENARIO_TYPES, check_type, generate
from .world.trajectory import Trajectory
from .world.world import NuplanLikeWorld

ENV_ID = "asscg/NuplanLike-v0"
N_POSES = 16
POSE_DT = 0.5
N_AGENTS = 10
N_ROUTE = 20
AGENT_F = 10
OBS_DIM = 5 + N_AGENTS * AGENT_F + N_ROUTE * 2 + 4


class NuplanLikeEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, scenario_type: str | None = None, score_with_expert: bool = False,
                 simulation_frequency: int = 10, cache_dir: str | None = None):
        if scenario_type is not None:
            check_type(scenario_type)
        self.scenario_type = scenario_type
        self.score_with_expert = score_with_expert
        self.simulation_frequency = simulation_frequency
        self.cache_dir = cache_dir
        big = np.float32(1e4)
        self.observation_space = spaces.Box(-big, big, shape=(OBS_DIM,), dtype=np.float32)
        lo = np.tile(np.array([-50.0, -320.0, -np.pi], np.float32), N_POSES)
        hi = np.tile(np.array([320.0, 320.0, np.pi], np.float32), N_POSES)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        self.world: NuplanLikeWorld | None = None
        self._bench = None
        self._obs = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        s = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        stype = options.get("scenario_type") or self.scenario_type or SCENARIO_TYPES[s % len(SCENARIO_TYPES)]
        check_type(stype)
        if self.score_with_expert:
            self._bench = NuplanLikeBenchmark(simulation_frequency=self.simulation_frequency,
                                              cache_dir=self.cache_dir)
            self._obs = self._bench.reset(Scenario(f"{stype}/{s}", stype, s, "gym"), s)
            self.world = self._bench.world
        else:
            self._bench = None
            self.world = NuplanLikeWorld(generate(stype, s), f"{stype}/{s}", self.simulation_frequency)
            self._obs = build_observation(self.world)
        return encode_observation(self._obs), {"scene_id": self.world.scene_id, "scenario_type": stype}

    def step(self, action):
        if self.world is None:
            raise RuntimeError("reset() before step()")
        traj = action_to_trajectory(np.asarray(action, np.float64), self._obs)
        if self._bench is not None:
            out = self._bench.step(traj)
            self._obs, done = out.observation, out.done
        else:
            self.world.step(traj)
            self._obs, done = build_observation(self.world), self.world.done
        reward, info = 0.0, {"frame": self.world.frame}
        if done:
            result = self._score()
            reward = float(result.score) / 100.0
            info["score"] = float(result.score)
            info["components"] = dict(result.components)
        return encode_observation(self._obs), reward, bool(done), False, info

    def _score(self):
        if self._bench is not None:
            return self._bench.score()
        return score_states(self.world.history_states(), self.world.lane_map(), None)


def action_to_trajectory(action: np.ndarray, obs) -> Trajectory:
    poses = action.reshape(N_POSES, 3)
    poses = np.concatenate([np.zeros((1, 3)), poses], 0)
    times = np.arange(N_POSES + 1) * POSE_DT
    return Trajectory.from_ego_frame(times, poses, obs.ego.rear_xy, obs.ego.heading, obs.scene_id)


def trajectory_to_action(traj: Trajectory, obs) -> np.ndarray:
    """The ``Box(48,)`` action that encodes ``traj`` (resampled at 0.5 s)."""
    times = np.arange(1, N_POSES + 1) * POSE_DT
    xy, h = traj.interpolate(times)
    t2 = Trajectory(np.concatenate([[0.0], times]), np.concatenate([traj.xy[:1], xy]), np.concatenate([[h[0]], h]))
    a = t2.to_ego_frame(obs.ego.rear_xy, obs.ego.heading)[1:].reshape(-1)
    lo = np.tile([-50.0, -320.0, -np.pi], N_POSES)
    hi = np.tile([320.0, 320.0, np.pi], N_POSES)
    return np.clip(a, lo, hi).astype(np.float32)


def encode_observation(obs) -> np.ndarray:
    e = obs.ego
    c, s = np.cos(e.heading), np.sin(e.heading)
    rot = np.array([[c, s], [-s, c]])
    lon_acc = float(e.acceleration_xy @ np.array([c, s]))
    limit = obs.speed_limit if np.isfinite(obs.speed_limit) else 0.0
    out = [np.array([e.speed, lon_acc, e.yaw_rate, e.steering, limit])]
    ag = np.zeros((N_AGENTS, AGENT_F))
    n = min(obs.agents.n, N_AGENTS)
    if n:
        a = obs.agents
        rel = (a.xy[:n] - e.rear_xy[None]) @ rot.T
        vel = a.velocity[:n] @ rot.T
        dh = a.heading[:n] - e.heading
        ag[:n] = np.column_stack([rel, np.cos(dh), np.sin(dh), vel, a.length[:n], a.width[:n],
                                  [k == "pedestrian" for k in a.kind[:n]], np.ones(n)])
    out.append(ag.ravel())
    targets = np.arange(1, N_ROUTE + 1) * 5.0
    rx = np.interp(targets, obs.route_s, obs.route_xy[:, 0])
    ry = np.interp(targets, obs.route_s, obs.route_xy[:, 1])
    out.append(((np.stack([rx, ry], -1) - e.rear_xy[None]) @ rot.T).ravel())
    light = np.zeros(4)
    best = None
    for lt in obs.lights:
        d = (lt.stop_xy - e.rear_xy) @ np.array([c, s])
        if d > -2.0 and np.linalg.norm(lt.stop_xy - e.rear_xy) < 150 and (best is None or d < best[0]):
            best = (d, lt.state)
    if best is not None:
        light[["green", "yellow", "red"].index(best[1])] = 1.0
        light[3] = best[0]
    out.append(light)
    vec = np.concatenate(out).astype(np.float32)
    return np.clip(vec, -1e4, 1e4)


def register_env() -> None:
    """Register ``asscg/NuplanLike-v0`` (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="asscg.adapters.nuplan_like.gym_env:NuplanLikeEnv",
                     max_episode_steps=150)


register_env()
