"""Hand-built scenes: a straight 3-lane road (lanes 3.5 m wide, centre lane y = 0) with optional agents."""

import json

import numpy as np
import pytest

from asscg.adapters.navsim_like.scene import N_STEPS, Scene


def make_scene(agents=(), speed=10.0, lane_ys=(-3.5, 0.0, 3.5), length=200.0):
    """agents: list of dicts with xy0 [2], v [2] (constant velocity), heading, length, width, kind."""
    x = np.arange(-20.0, length, 1.0)
    lanes = [np.stack([x, np.full_like(x, y)], -1) for y in lane_ys]
    offsets = np.cumsum([0] + [len(l) for l in lanes])
    t = (np.arange(N_STEPS) - 15) * 0.1
    m = len(agents)
    xy = np.zeros((m, N_STEPS, 2))
    vel = np.zeros((m, N_STEPS, 2))
    for i, a in enumerate(agents):
        xy[i] = np.asarray(a["xy0"], float) + np.asarray(a.get("v", (0, 0)), float) * t[:, None]
        vel[i] = a.get("v", (0, 0))
    hist = np.stack([speed * np.array([-1.5, -1.0, -0.5, 0.0]), np.zeros(4), np.zeros(4)], -1)
    ids = [f"l{i}" for i in range(len(lanes))]
    meta = {"ids": ids, "successors": [[] for _ in ids], "left": [None] * len(ids), "right": [None] * len(ids)}
    ts = np.arange(1, 9) * 0.5
    return Scene(
        scene_id="test/0/0", scenario_type="test", seed=0, t0_frame=0, ego_history=hist,
        ego_velocity=np.array([speed, 0.0]), ego_acceleration=np.zeros(2), ego_steering=0.0, command=1,
        expert_poses=np.stack([speed * ts, np.zeros(8), np.zeros(8)], -1),
        agent_kind=np.array([a.get("kind", 0) for a in agents], np.int64),
        agent_length=np.array([a.get("length", 4.5) for a in agents], float),
        agent_width=np.array([a.get("width", 2.0) for a in agents], float), agent_xy=xy,
        agent_heading=np.array([[a.get("heading", 0.0)] * N_STEPS for a in agents], float).reshape(m, N_STEPS),
        agent_velocity=vel, lane_xy=np.concatenate(lanes), lane_offsets=offsets.astype(np.int64),
        lane_width=np.full(len(lanes), 3.5), lane_speed_limit=np.full(len(lanes), 15.0),
        lane_flags=np.zeros((len(lanes), 3), bool), lane_meta=json.dumps(meta), route_xy=lanes[len(lanes) // 2],
        route_speed_limit=np.full(len(x), 15.0), light_xy=np.zeros((0, 2)), light_state=np.zeros((0, N_STEPS), np.int64),
        junction=np.zeros((0, 2)))


def straight(speed=10.0, y=0.0, decel=0.0):
    t = np.arange(1, 9) * 0.5
    x = speed * t - 0.5 * decel * t ** 2
    return np.stack([x, np.full(8, y), np.zeros(8)], -1)


@pytest.fixture
def scene_factory():
    return make_scene


TINY_TYPE = "changing_lane"


def tiny_options(root, **extra) -> dict:
    """``benchmark.options`` of a tiny instance over the hand-built store at ``root`` (see ``tiny_store``)."""
    return {"types": [TINY_TYPE], "t0_frames": [10], "val_t0_frames": [10], "train_seeds": 1, "val_seeds": 1,
            "test_seeds": 1, "fast_epochs": 1, "slow_epochs": 1, "batch_size": 4, "workers": 1,
            "scene_root": str(root), **extra}


def tiny_overrides(root, **extra) -> list[str]:
    """``tiny_options`` as CLI overrides."""
    return [f"benchmark.options.{k}={json.dumps(v)}" for k, v in tiny_options(root, **extra).items()]


def tiny_store(root, **extra):
    """navtrain, navval and navtest of two hand-built scenes each (a free road; a slower car ahead), with the
    manifests the options of ``tiny_options`` expect, so a run's prepare stage generates nothing."""
    import dataclasses

    from asscg.adapters.navsim_like.options import NavsimLikeOptions
    from asscg.adapters.navsim_like.store import SceneStore, _spec_dict, versions, write_shard
    from asscg.adapters.navsim_like.suite import split_specs
    from asscg.core.io import sha256_file

    opts = tiny_options(root, **extra)
    o = NavsimLikeOptions(**{k: tuple(v) if isinstance(v, list) else v for k, v in opts.items()})
    store = SceneStore(root)
    for spec in split_specs(o):
        scenes = [dataclasses.replace(make_scene(agents), scene_id=f"{TINY_TYPE}/{spec.seed0 + i}/10",
                                      scenario_type=TINY_TYPE, seed=spec.seed0 + i, t0_frame=10)
                  for i, agents in enumerate([(), [{"xy0": (30.0, 0.0), "v": (4.0, 0.0)}]])]
        d = store.manifest_path(spec.name).parent
        write_shard(d / f"{TINY_TYPE}.parquet", scenes)
        man = {**versions(), "split": spec.name, "spec": _spec_dict(spec),
               "shards": {TINY_TYPE: {"file": f"{TINY_TYPE}.parquet", "sha256": sha256_file(d / f"{TINY_TYPE}.parquet"),
                                      "scene_ids": [s.scene_id for s in scenes]}}}
        store.manifest_path(spec.name).write_text(json.dumps(man))
    return store
