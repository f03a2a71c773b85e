"""The gymnasium wrapper passes the env checker; registration is idempotent."""

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env


def test_check_env_and_registration():
    from asscg.adapters.nuplan_like import gym_env

    gym_env.register_env()
    gym_env.register_env()
    env = gym.make(gym_env.ENV_ID, scenario_type="high_lateral_acceleration")
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=4)
    assert obs.shape == (gym_env.OBS_DIM,) and info["scenario_type"] == "high_lateral_acceleration"


def test_action_roundtrip_and_episode_end():
    from asscg.adapters.nuplan_like.gym_env import NuplanLikeEnv, trajectory_to_action
    from asscg.adapters.nuplan_like.planners import make_planner

    env = NuplanLikeEnv(scenario_type="high_lateral_acceleration")
    env.reset(seed=1)
    p = make_planner("idm")
    total, done, steps = 0.0, False, 0
    while not done and steps < 150:
        a = trajectory_to_action(p.plan(env._obs), env._obs)
        assert env.action_space.contains(a)
        _, r, done, trunc, info = env.step(a)
        total, steps = total + r, steps + 1
    assert done and steps == 150 and 0.0 <= total <= 1.0 and "score" in info
    assert np.isfinite(total)
