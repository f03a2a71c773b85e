"""Scenes from expert rollouts: run the nuplan_like privileged expert closed loop, snapshot it at t0 frames.

A rollout of (type, seed) runs until the last snapshot's t0 + 5 s; each snapshot keeps 1.5 s of history and
the logged (non-reactive, from the scene's point of view) future of every agent, plus the expert's own poses.
Scenes whose background vehicles collide near the ego are regenerated with the next attempt, as the closed-loop
benchmark does.

Unsolvable snapshots are dropped (NAVSIM curates navtrain / navtest the same way, removing scenes whose log is
unusable as a reference): a snapshot is kept only if the *logged* expert states over its 4 s horizon (10 Hz, no
tracker) have no at-fault collision under the PDMS collision typing -- i.e. the expert itself did not crash into
an agent, and no agent cut into it so that the log shows an at-fault overlap.
"""

from __future__ import annotations

import json

import numpy as np

from asscg.adapters.nuplan_like import world as nl_world
from asscg.adapters.nuplan_like.planners import ExpertPlanner
from asscg.adapters.nuplan_like.world import REJECT_RADIUS_M, NuplanLikeWorld, build_observation, build_privileged

from .scene import FUT, HIST, KIND_PEDESTRIAN, KIND_VEHICLE, LIGHT_STATES, N_POSES, Scene, to_local, wrap

MAP_RADIUS_M = 100.0  # NAVSIM map_radius: agents and lanes farther than this at t0 are dropped
LANE_RADIUS_M = 120.0
MAX_ATTEMPTS = 3


def driving_command(route_local: np.ndarray) -> int:
    """0 left / 1 straight / 2 right from the route ahead in the ego frame: a turn (heading change > 0.5 rad
    within 40 m) or a lateral offset > 2.5 m at 30 m (a lane change) decides; else straight."""
    ahead = route_local[route_local[:, 0] > 0.0]
    if len(ahead) < 3:
        return 1
    d = np.diff(ahead, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])
    h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    dh = float(np.interp(40.0, s[1:], h) - h[0])
    lat = float(np.interp(30.0, s, ahead[:, 1]))
    if dh > 0.5 or (abs(dh) <= 0.5 and lat > 2.5):
        return 0
    if dh < -0.5 or (abs(dh) <= 0.5 and lat < -2.5):
        return 2
    return 1


def rollout(scenario_type: str, seed: int, t0_frames: tuple[int, ...]):
    """Run the expert until max(t0) + 5 s. Returns (world, {t0: observation at t0}) of the accepted attempt."""
    last = max(t0_frames) + FUT
    for attempt in range(MAX_ATTEMPTS):
        world = NuplanLikeWorld(nl_world.generate(scenario_type, seed, attempt), f"{scenario_type}/{seed}",
                                n_frames=last)
        planner = ExpertPlanner()
        planner.reset(None)
        obs_at = {}
        while not world.done:
            if world.frame in t0_frames:
                obs_at[world.frame] = build_observation(world)
            world.step(planner.plan(build_privileged(world)))
        near = [c for c in world.background_collisions if c["distance_to_ego_m"] < REJECT_RADIUS_M]
        if not near or attempt + 1 == MAX_ATTEMPTS:
            return world, obs_at
    raise RuntimeError("unreachable")


def snapshot(world, obs, t0: int) -> Scene:
    """The scene at frame ``t0`` of a finished rollout, in the ego frame at t0."""
    snaps = {s.frame: s for s in world.snapshots}
    now = snaps[t0]
    o_xy, o_h = now.ego_rear, now.ego_heading
    frames = [snaps[f] for f in range(t0 - HIST, t0 + FUT + 1)]
    hist = [snaps[t0 - k] for k in (15, 10, 5, 0)]
    ego_history = np.array([[*to_local(s.ego_rear, o_xy, o_h), wrap(s.ego_heading - o_h)] for s in hist])
    fut = [snaps[t0 + 5 * (k + 1)] for k in range(N_POSES)]
    expert = np.array([[*to_local(s.ego_rear, o_xy, o_h), wrap(s.ego_heading - o_h)] for s in fut])
    c, s_ = np.cos(o_h), np.sin(o_h)
    rot = np.array([[c, s_], [-s_, c]])
    speed_vec = now.ego_speed * np.array([np.cos(now.ego_heading), np.sin(now.ego_heading)])
    acc_local = rot @ now.ego_acc
    # agents within the map radius at t0
    m = len(world.agents)
    if m:
        xy = np.stack([f.agent_xy for f in frames], 1)  # [M, T, 2]
        keep = np.linalg.norm(xy[:, HIST] - now.ego_center[None], axis=1) < MAP_RADIUS_M
    else:
        xy, keep = np.zeros((0, len(frames), 2)), np.zeros(0, bool)
    idx = np.flatnonzero(keep)
    if m:
        a_xy = to_local(xy[idx], o_xy, o_h)
        a_h = wrap(np.stack([f.agent_heading for f in frames], 1)[idx] - o_h)
        a_v = np.einsum("ij,mtj->mti", rot, np.stack([f.agent_vel for f in frames], 1)[idx])
    else:
        a_xy, a_h, a_v = np.zeros((0, len(frames), 2)), np.zeros((0, len(frames))), np.zeros((0, len(frames), 2))
    kinds = np.array([KIND_PEDESTRIAN if world.agent_kind[i] == "pedestrian" else KIND_VEHICLE for i in idx], np.int64)
    # lanes near the ego
    ids, pts, offsets, widths, limits, flags, succ, left, right = [], [], [0], [], [], [], [], [], []
    route_ids = set(world.route_ids)
    for lid, g in world.lanes.items():
        local = to_local(g.xy, o_xy, o_h)
        if np.min(np.linalg.norm(local, axis=1)) > LANE_RADIUS_M:
            continue
        ids.append(lid)
        pts.append(local)
        offsets.append(offsets[-1] + len(local))
        widths.append(g.width)
        limits.append(g.speed_limit)
        flags.append([g.is_connector, g.in_intersection, lid in route_ids])
        succ.append(list(g.successors))
        left.append(g.left)
        right.append(g.right)
    keep_ids = set(ids)
    succ = [[x for x in ss if x in keep_ids] for ss in succ]
    left = [x if x in keep_ids else None for x in left]
    right = [x if x in keep_ids else None for x in right]
    route_local = to_local(obs.route_xy, o_xy, o_h)
    lights = world.setup.lights
    light_xy, light_state = [], []
    for lo in obs.lights:
        light_xy.append(to_local(lo.stop_xy, o_xy, o_h))
        lt = next(x for x in lights if x.light_id == lo.light_id)
        light_state.append([LIGHT_STATES.index(lt.state_at(f.time_s)) for f in frames])
    setup = world.setup
    junction = np.zeros((0, 2))
    if setup.junction_center is not None:
        cx, cy = setup.junction_center
        r = setup.junction_radius
        junction = to_local(np.array([[cx - r, cy - r], [cx + r, cy - r], [cx + r, cy + r], [cx - r, cy + r]]), o_xy, o_h)
    stype, seed = world.scene_id.rsplit("/", 1)
    return Scene(
        scene_id=f"{world.scene_id}/{t0}", scenario_type=stype, seed=int(seed), t0_frame=int(t0),
        ego_history=ego_history, ego_velocity=rot @ speed_vec, ego_acceleration=acc_local,
        ego_steering=float(now.ego_steering), command=driving_command(route_local), expert_poses=expert,
        agent_kind=kinds, agent_length=world.agent_length[idx].astype(float),
        agent_width=world.agent_width[idx].astype(float), agent_xy=a_xy, agent_heading=a_h, agent_velocity=a_v,
        lane_xy=np.concatenate(pts) if pts else np.zeros((0, 2)), lane_offsets=np.array(offsets, np.int64),
        lane_width=np.array(widths, float), lane_speed_limit=np.array(limits, float),
        lane_flags=np.array(flags, bool).reshape(-1, 3),
        lane_meta=json.dumps({"ids": ids, "successors": succ, "left": left, "right": right}),
        route_xy=route_local, route_speed_limit=np.asarray(obs.route_speed_limit, float),
        light_xy=np.array(light_xy, float).reshape(-1, 2),
        light_state=np.array(light_state, np.int64).reshape(len(light_xy), len(frames)), junction=junction)


def logged_states(world, t0: int):
    """The expert's logged rear-axle states at t0 .. t0 + 4 s (10 Hz) in the ego frame at t0, as ``SimStates``."""
    from .simulate import N_SIM, WHEEL_BASE, SimStates

    snaps = {s.frame: s for s in world.snapshots}
    now = snaps[t0]
    seq = [snaps[t0 + k] for k in range(N_SIM + 1)]
    xy = to_local(np.array([s.ego_rear for s in seq]), now.ego_rear, now.ego_heading)
    h = np.unwrap(wrap(np.array([s.ego_heading for s in seq]) - now.ego_heading))
    v = np.array([s.ego_speed for s in seq])
    acc = np.gradient(v, 0.1)
    steer = np.array([s.ego_steering for s in seq])
    return SimStates(xy[None, :, 0], xy[None, :, 1], h[None], v[None], acc[None], steer[None],
                     (v * np.tan(steer) / WHEEL_BASE)[None])


def expert_log_at_fault(scene: Scene, states) -> bool:
    """True when the logged expert states have an at-fault collision (NC < 1) in ``scene``."""
    from .pdms import ego_areas, no_at_fault_collisions, scene_lane_map

    multiple, non_drivable, _ = ego_areas(scene_lane_map(scene), states.center(), states.heading)
    nc, _ = no_at_fault_collisions(scene, states, multiple, non_drivable)
    return bool(nc[0] < 1.0)


def scenes_of_rollout(scenario_type: str, seed: int, t0_frames: tuple[int, ...]) -> list[Scene]:
    """The usable snapshots of one expert rollout (one rollout serves several scenes; see the module docstring
    for the filter)."""
    world, obs_at = rollout(scenario_type, seed, tuple(t0_frames))
    out = []
    for t0 in t0_frames:
        scene = snapshot(world, obs_at[t0], t0)
        if not expert_log_at_fault(scene, logged_states(world, t0)):
            out.append(scene)
    return out
