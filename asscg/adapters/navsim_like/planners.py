"""Reference planners on a scene: PDM-Closed (privileged: map and current tracks) and constant velocity.

PDM-Closed as NAVSIM builds it: the route centreline shifted by lateral offsets {-1, 0, +1} m x IDM target
speeds {0.2 .. 1.0} x the speed limit (headway 1.5 s, a_max 1.5, d_max 3.0, min gap 1.0 m) = 15 proposals;
agents are forecast at constant velocity (it does not see the logged future); the stop lines of lights that are
red at t0 and lie on a proposal's path are static obstacles of that path (PDM-Closed's observation adds red-light
lane connectors as objects, with the light state held over the horizon); every proposal is simulated and
scored with the PDM score against that forecast, and the best one is returned as 8 poses.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from asscg.adapters.nuplan_like.world import IDMConfig, idm_rollout_arrays, route_path

from .pdms import score_proposals, scene_lane_map
from .scene import HIST, LIGHT_STATES, N_POSES, N_STEPS, POSE_DT, Scene
from .simulate import DT, LENGTH, REAR_TO_CENTER, WIDTH

SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
LATERAL_OFFSETS = (0.0, -1.0, 1.0)
IDM = IDMConfig(accel=1.5, decel=3.0, jam_gap=1.0, time_gap=1.5)
RED_LIGHT_LATERAL_M = 2.0  # a stop-line point this close to the path is on it (half a lane)
TIMES = np.round(np.arange(0, 41) * DT, 6)


def constant_velocity(scene: Scene) -> np.ndarray:
    """[8, 3] poses straight ahead at the current speed (the NAVSIM constant-velocity baseline)."""
    t = np.arange(1, N_POSES + 1) * POSE_DT
    return np.stack([scene.speed * t, np.zeros(N_POSES), np.zeros(N_POSES)], -1)


def cv_forecast(scene: Scene) -> Scene:
    """The scene with every agent's future replaced by a constant-velocity extrapolation from t0."""
    k = np.arange(N_STEPS) - HIST
    fut = k > 0
    xy = scene.agent_xy.copy()
    xy[:, fut] = scene.agent_xy[:, HIST, None] + scene.agent_velocity[:, HIST, None] * (k[fut] * DT)[None, :, None]
    h = scene.agent_heading.copy()
    h[:, fut] = scene.agent_heading[:, HIST, None]
    v = scene.agent_velocity.copy()
    v[:, fut] = scene.agent_velocity[:, HIST, None]
    return dataclasses.replace(scene, agent_xy=xy, agent_heading=h, agent_velocity=v)


def _route_obs(scene: Scene):
    r = scene.route_xy
    d = np.diff(r, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])
    h = np.unwrap(np.concatenate([np.arctan2(d[:, 1], d[:, 0]), [np.arctan2(d[-1, 1], d[-1, 0])]]))
    ego = SimpleNamespace(rear_xy=np.zeros(2), speed=scene.speed)
    return SimpleNamespace(route_s=s, route_xy=r, route_heading=h, route_speed_limit=scene.route_speed_limit, ego=ego)


def _leaders(path, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """[M, K] rear-bumper arc length and speed of the constant-velocity agents inside the path's corridor."""
    m = scene.n_agents
    if m == 0:
        return np.zeros((0, len(TIMES))), np.zeros((0, len(TIMES)))
    xy = scene.agent_xy[:, HIST, None] + scene.agent_velocity[:, HIST, None] * TIMES[None, :, None]
    s_a, lat = path.project_points(xy.reshape(-1, 2))
    s_a, lat = s_a.reshape(m, -1), lat.reshape(m, -1)
    inside = (np.abs(lat) < 0.5 * (WIDTH + scene.agent_width[:, None]) + 0.3) & (s_a > 0)
    speed = np.linalg.norm(scene.agent_velocity[:, HIST], axis=1)
    rear = s_a - 0.5 * scene.agent_length[:, None]
    return np.where(inside, rear, np.inf), np.where(inside, speed[:, None], 0.0)


def _red_lights(path, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """[K, T] arc length (and zero speed) of the stop lines red at t0 that lie on the path ahead."""
    red = scene.light_state[:, HIST] == LIGHT_STATES.index("red") if len(scene.light_xy) else np.zeros(0, bool)
    if not red.any():
        return np.zeros((0, len(TIMES))), np.zeros((0, len(TIMES)))
    s_l, lat = path.project_points(scene.light_xy[red])
    on = (np.abs(lat) < RED_LIGHT_LATERAL_M) & (s_l > REAR_TO_CENTER + 0.5 * LENGTH)  # not yet passed by the front
    s_l = s_l[on]
    return np.repeat(s_l[:, None], len(TIMES), 1), np.zeros((len(s_l), len(TIMES)))


def pdm_closed_proposals(scene: Scene) -> np.ndarray:
    """[15, 8, 3] proposal poses in the ego frame."""
    obs = _route_obs(scene)
    out = []
    for off in LATERAL_OFFSETS:
        path = route_path(obs, off, length_m=150.0)
        lead_s, lead_v = _leaders(path, scene)
        red_s, red_v = _red_lights(path, scene)
        lead_s, lead_v = np.concatenate([lead_s, red_s]), np.concatenate([lead_v, red_v])
        for f in SPEED_FRACTIONS:
            s, _ = idm_rollout_arrays(scene.speed, path, lead_s, lead_v, IDM, speed_factor=f,
                                      front_offset=REAR_TO_CENTER + 0.5 * LENGTH, times=TIMES)
            xy, h = path.at(s[5::5])
            out.append(np.concatenate([xy, h[:, None]], -1))
    return np.array(out)


def pdm_closed(scene: Scene, lane_map=None) -> np.ndarray:
    """[8, 3] the best PDM-Closed proposal under a constant-velocity forecast."""
    props = pdm_closed_proposals(scene)
    res = score_proposals(cv_forecast(scene), props, lane_map or scene_lane_map(scene))
    return props[int(np.argmax(res.score))]
