"""``idm``: follow the route centreline with the Intelligent Driver Model (the paper's IDM row).

Leaders are the agents whose box centre currently lies in the ego's corridor along the route (|lateral| below
half the two widths + 0.5 m), predicted at constant speed along the path; red lights are stopped leaders at the
stop line. It does not anticipate crossing traffic or pedestrians before they enter the corridor, and it
merges onto the route lane immediately (no gap search).

It lives in the world because it is also the world's warm-up controller (``keep_lane=True``, frames -20..-1);
:mod:`asscg.adapters.nuplan_like.planners` registers it as the ``idm`` reference planner.
"""

from __future__ import annotations

import numpy as np

from .geometry import TIMES, IDMConfig, current_lane_path, idm_rollout, route_path, stop_line_obstacles, to_trajectory


class IDMPlanner:
    name = "idm"
    privileged = False

    def __init__(self, cruise_speed: float | None = None, config: IDMConfig | None = None,
                 corridor_margin: float = 0.5, keep_lane: bool = False):
        self.cruise_speed = cruise_speed
        self.keep_lane = keep_lane  # follow the current lane instead of the route (the warm-up controller)
        self.config = config or IDMConfig()
        self.corridor_margin = corridor_margin

    def reset(self, scenario=None) -> None:
        pass

    def plan(self, obs):
        path = current_lane_path(obs) if self.keep_lane else None
        if path is None:
            path = route_path(obs)
        ego = obs.ego
        leaders = []
        ag = obs.agents
        if ag.n:
            s_a, lat = path.project_points(ag.xy)
            h_path = np.interp(s_a, path.s, path.heading)
            v_along = ag.velocity[:, 0] * np.cos(h_path) + ag.velocity[:, 1] * np.sin(h_path)
            for i in range(ag.n):
                if s_a[i] < 0.0 or s_a[i] > path.s[-1] - 1.0:
                    continue
                if abs(lat[i]) > 0.5 * (ego.width + ag.width[i]) + self.corridor_margin:
                    continue
                rear = s_a[i] - 0.5 * ag.length[i]
                if rear < 1.0:  # beside or behind the rear axle
                    continue
                va = max(float(v_along[i]), 0.0)
                leaders.append((rear + va * TIMES, np.full(len(TIMES), va)))
        leaders += stop_line_obstacles(obs, path, TIMES, ego.speed)
        s, _ = idm_rollout(ego.speed, path, leaders, self.config, cruise=self.cruise_speed,
                           front_offset=ego.rear_axle_to_center + 0.5 * ego.length)
        return to_trajectory(path, s, obs.scene_id)
