import hashlib

import numpy as np


def run_frames(scenario_type, seed, planner_name="idm", frames=5, simulation_frequency=10):
    from asscg.adapters.nuplan_like.world.observation import build_observation, build_privileged
    from asscg.adapters.nuplan_like.planners import make_planner
    from asscg.adapters.nuplan_like.world.scenarios import generate
    from asscg.adapters.nuplan_like.world.world import NuplanLikeWorld

    w = NuplanLikeWorld(generate(scenario_type, seed), f"{scenario_type}/{seed}", simulation_frequency)
    p = make_planner(planner_name)
    p.reset(None)
    for _ in range(frames):
        w.step(p.plan(build_privileged(w) if p.privileged else build_observation(w)))
    return w


def state_hash(world) -> str:
    h = hashlib.sha256()
    for s in world.snapshots:
        h.update(np.ascontiguousarray(s.agent_xy).tobytes())
        h.update(np.ascontiguousarray(s.ego_rear).tobytes())
        h.update(np.float64(s.ego_heading).tobytes())
    return h.hexdigest()
