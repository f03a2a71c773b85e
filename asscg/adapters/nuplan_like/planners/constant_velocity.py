"""``constant_velocity``: keep the current speed and heading for 8 s (a straight line)."""

from __future__ import annotations

import numpy as np

from ..world.trajectory import Trajectory

TIMES = np.round(np.arange(0, 81) * 0.1, 6)


class ConstantVelocityPlanner:
    name = "constant_velocity"
    privileged = False

    def reset(self, scenario=None) -> None:
        pass

    def plan(self, obs) -> Trajectory:
        e = obs.ego
        d = np.array([np.cos(e.heading), np.sin(e.heading)])
        xy = e.rear_xy[None, :] + (e.speed * TIMES)[:, None] * d[None, :]
        return Trajectory(TIMES, xy, np.full(TIMES.shape, e.heading), obs.scene_id)
