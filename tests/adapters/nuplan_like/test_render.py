"""The render tool: its episode runs through the core's frame step and equals the planner driving the world."""

from _helpers import run_frames, state_hash

from asscg.adapters.nuplan_like.tools.render import render_world, run_episode


def test_render_episode_is_the_planner_driving_the_world(tmp_path):
    world = run_episode("changing_lane", 3, "idm", n_frames=6)
    assert world.frame == 6 and world.scene_id == "changing_lane/3"
    # the scene's accepted attempt is its first one: the same states as the planner stepping a fresh world
    assert state_hash(world) == state_hash(run_frames("changing_lane", 3, "idm", frames=6))
    assert all(s.plan_xy is not None for s in world.episode_snapshots()[1:])
    out = render_world(world, tmp_path / "ep.gif", every=3)
    assert out.stat().st_size > 1000
