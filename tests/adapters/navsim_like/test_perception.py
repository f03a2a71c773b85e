"""The perceive-and-plan slow branch: BEV targets, decoding, the perceived scene and planning on it, training."""

import dataclasses

import numpy as np
import pytest
import torch

from asscg.adapters.navsim_like.perception import (OUT_FIELDS, PERCEPTION, PerceivePlanBranch, Perceived,
                                                   PerceptionConfig, PerceptionNet, batch_inputs, decode,
                                                   load_perception, pad_lights, perceived_scene, perception_inputs,
                                                   perception_loss, perception_targets, train_perception)
from asscg.adapters.navsim_like.planners import pdm_closed
from asscg.adapters.navsim_like.scene import HIST, KIND_PEDESTRIAN, N_STEPS
from asscg.core.checkpoint import CheckpointMismatch

from .conftest import make_scene

LEAD = {"xy0": (20.3, 0.4), "v": (5.0, 0.0), "length": 4.6, "width": 1.9}
PED = {"xy0": (30.0, -7.0), "v": (0.0, 1.2), "heading": np.pi / 2, "length": 0.6, "width": 0.6,
       "kind": KIND_PEDESTRIAN}


def _as_logits(target: np.ndarray) -> np.ndarray:
    """Net outputs that decode to exactly the targets (objectness as a confident logit, kinds as one-hot logits)."""
    out = target.copy()
    out[:, 0] = np.where(target[:, 0] == 1.0, 8.0, -8.0)
    out[:, 9:] = target[:, 9:] * 8.0
    return out


def test_targets_mark_each_true_box_in_its_cell_and_decode_back_to_it():
    scene = make_scene([LEAD, PED, {"xy0": (120.0, 0.0)}])  # the third lies beyond the grid
    t = perception_targets(scene)
    nx, ny = PERCEPTION.shape
    assert t.shape == (nx * ny, len(OUT_FIELDS)) and (t[:, 0] == 1).sum() == 2  # centre cells
    assert 0 < t[:, 0][t[:, 0] < 1].max() < 1  # the heatmap around them
    seen = decode(_as_logits(t), np.zeros((0, 3)))
    order = np.argsort(seen.xy[:, 0])
    np.testing.assert_allclose(seen.xy[order], [[20.3, 0.4], [30.0, -7.0]], atol=1e-5)
    np.testing.assert_allclose(seen.velocity[order], [[5.0, 0.0], [0.0, 1.2]], atol=1e-5)
    np.testing.assert_allclose(seen.length[order], [4.6, 0.6], rtol=1e-5)
    np.testing.assert_allclose(seen.heading[order], [0.0, np.pi / 2], atol=1e-5)
    assert list(seen.kind[order]) == [0, KIND_PEDESTRIAN]


def test_decode_keeps_local_maxima_above_the_threshold_only():
    nx, ny = PERCEPTION.shape
    out = np.zeros((nx * ny, len(OUT_FIELDS)), np.float32)
    out[:, 0] = -8.0
    out[5 * ny + 16, 0] = 2.0   # a peak
    out[5 * ny + 17, 0] = 1.0   # its weaker neighbour: suppressed
    out[20 * ny + 3, 0] = -2.0  # p = 0.12 < threshold 0.2
    seen = decode(out, np.array([[0.0, 0.1, 3.0]]))
    assert len(seen.xy) == 1 and seen.score[0] == pytest.approx(1 / (1 + np.exp(-2.0)))
    assert list(seen.light_state) == [2]


def test_perceived_scene_moves_the_boxes_at_their_velocity_and_holds_the_light_states():
    scene = make_scene([LEAD])
    scene = dataclasses.replace(scene, light_xy=np.array([[40.0, 0.0]]),
                                light_state=np.zeros((1, N_STEPS), np.int64))
    seen = Perceived(xy=np.array([[10.0, 3.5]]), heading=np.zeros(1), velocity=np.array([[2.0, 0.0]]),
                     length=np.array([4.0]), width=np.array([2.0]), kind=np.zeros(1, np.int64), score=np.ones(1),
                     light_state=np.array([2]))
    p = perceived_scene(scene, seen)
    assert p.n_agents == 1 and p.lane_meta == scene.lane_meta and np.array_equal(p.route_xy, scene.route_xy)
    np.testing.assert_allclose(p.agent_xy[0, HIST], [10.0, 3.5])
    np.testing.assert_allclose(p.agent_xy[0, HIST + 10], [12.0, 3.5])  # 1 s later at 2 m/s
    assert (p.light_state == 2).all()
    with pytest.raises(ValueError, match="0 light states for the 1 lights"):
        perceived_scene(scene, dataclasses.replace(seen, light_state=np.zeros(0, np.int64)))


def test_planning_on_a_perfect_perception_is_pdm_closed_and_a_missed_car_is_driven_into():
    """With every box perceived exactly, the branch's plan is PDM-Closed's on the true scene; when perception
    misses the slow car ahead, the plan drives at the speed limit through it (the branch's own failure mode)."""
    scene = make_scene([{"xy0": (15.0, 0.0), "v": (2.0, 0.0)}])
    t = perception_targets(scene)
    perfect = decode(_as_logits(t), np.zeros((0, 3)))
    truth = pdm_closed(scene)
    np.testing.assert_allclose(pdm_closed(perceived_scene(scene, perfect)), truth, atol=1e-3)
    blind = dataclasses.replace(perfect, xy=perfect.xy[:0], heading=perfect.heading[:0],
                                velocity=perfect.velocity[:0], length=perfect.length[:0], width=perfect.width[:0],
                                kind=perfect.kind[:0], score=perfect.score[:0])
    assert pdm_closed(perceived_scene(scene, blind))[-1, 0] > truth[-1, 0] + 10.0


def test_loss_is_small_for_outputs_that_match_the_targets_and_large_otherwise():
    scene = make_scene([LEAD, PED])
    t = torch.from_numpy(perception_targets(scene))[None]
    _, _, st, mask = pad_lights([np.zeros((0, 2))], [np.zeros(0, bool)])
    good = perception_loss(torch.from_numpy(_as_logits(t[0].numpy()))[None], torch.zeros(1, 1, 3), t, st, mask)
    bad = torch.from_numpy(_as_logits(t[0].numpy()))[None].clone()
    bad[..., 7] += 1.0  # every velocity off by VEL_SCALE m/s
    worse = perception_loss(bad, torch.zeros(1, 1, 3), t, st, mask)
    assert float(good) < 0.01 and float(worse) == pytest.approx(float(good) + 1.0, abs=1e-4)  # 1 per box
    with pytest.raises(ValueError, match="9 traffic lights, the net reads at most 8"):
        pad_lights([np.zeros((9, 2))], [np.zeros(9, bool)])


def test_inputs_are_two_stitched_frames_and_the_net_checks_their_size():
    scene = make_scene([LEAD])
    x = perception_inputs(scene)
    c = PERCEPTION
    assert x.images.shape == (c.frames, c.img_h, 3 * c.img_w, 3) and x.images.dtype == np.uint8
    g = int(np.prod(c.shape))
    assert x.cell_uv.shape == (c.frames, len(c.heights), g, 2) and x.cell_seen.shape == (c.frames, len(c.heights), g)
    assert x.light_uv.shape == (0, 2)
    assert not np.array_equal(x.images[0], x.images[1])  # the lead moved between t0 - 0.5 s and t0
    # the cameras see ahead and to the sides, not behind the ego
    centres = c.cell_centres()
    assert x.cell_seen[-1, 0][centres[:, 0] > 10].mean() > 0.9 and not x.cell_seen[-1, 0][
        (centres[:, 0] < -4) & (np.abs(centres[:, 1]) < 2)].any()
    net = PerceptionNet()
    cells, lights = net(*batch_inputs([x])[:5])
    assert cells.shape == (1, g, len(OUT_FIELDS)) and lights.shape == (1, 1, 3)
    from asscg.adapters.navsim_like.camera import ImageSizeError

    with pytest.raises(ImageSizeError, match="perception net expects images"):
        net(torch.zeros(1, c.frames, 3, c.img_h, c.img_w), *batch_inputs([x])[1:5])
    with pytest.raises(ValueError, match="PerceptionConfig.grid_x must be"):
        PerceptionConfig(grid_x=(0.0, 5.0))


def test_a_cell_looks_up_the_image_where_its_object_is_drawn():
    """The calibrated projection of a box's centre column lands on the box's pixels (vehicle colour) in the
    front, the left and the right camera, and in each of the two frames where the box was at that time."""
    from asscg.adapters.navsim_like.camera import Renderer

    r = Renderer(PERCEPTION.camera())
    for xy in ((18.0, 0.0), (4.0, 12.0), (6.0, -14.0)):
        scene = make_scene([{"xy0": xy, "v": (0.0, 0.0), "length": 4.6, "width": 2.0}], speed=0.0)
        img = r.render(scene)
        uv, seen = r.project(scene, np.array([[*xy, 0.8]]))
        assert seen[0]
        u, v = (int(round(a)) for a in uv[0])
        b, g_, rr = (int(q) for q in img[v, u])
        assert b > rr and b > 90 and abs(g_ - 80) < 60, (xy, img[v, u])  # the vehicle's blue-ish BGR shade
    # a car moving at 6 m/s is at x = 17 m at t0 - 0.5 s and at 20 m at t0: each frame's lookup of the cell that
    # holds it then lands on its pixels, and the lookups of the two positions differ
    moving = make_scene([{"xy0": (20.0, 0.0), "v": (6.0, 0.0)}], speed=0.0)
    x = perception_inputs(moving)
    uv = []
    for frame, (step, at) in enumerate(((10, 17.0), (15, 20.0))):
        (u, v), = r.project(moving, np.array([[at, 0.0, 0.8]]), step)[0]
        b, g_, rr = (int(q) for q in x.images[frame][int(round(v)), int(round(u))])
        assert b > rr and b > 90 and abs(g_ - 80) < 60, (step, x.images[frame][int(round(v)), int(round(u))])
        uv.append((u, v))
    assert uv[0] != uv[1]


def test_training_lowers_the_loss_resumes_and_loads_into_the_branch(tmp_path):
    scenes = [make_scene([LEAD]), make_scene([PED]), make_scene([]), make_scene([LEAD, PED])]
    stem = train_perception(scenes, tmp_path, epochs=2, batch_size=2, lr=3e-3, progress=False)
    from asscg.core.checkpoint import read_checkpoint_meta

    meta = read_checkpoint_meta(stem)
    assert meta["epochs_done"] == 2 and meta["branch_kind"] == "perceive_plan"
    more = train_perception(scenes, tmp_path, epochs=12, batch_size=2, lr=3e-3, progress=False)  # resumes at 2
    assert read_checkpoint_meta(more)["epochs_done"] == 12 and read_checkpoint_meta(more)["loss"] < meta["loss"]
    branch = load_perception(more)
    assert isinstance(branch, PerceivePlanBranch)
    poses = branch.plan(scenes[0])
    assert poses.shape == (8, 3) and np.isfinite(poses).all()
    # a checkpoint of another architecture is refused
    from asscg.adapters.navsim_like.train_branch import build_branch
    from asscg.core.checkpoint import load_checkpoint

    with pytest.raises(CheckpointMismatch):
        load_checkpoint(more, build_branch("slow"), expected={k: v for k, v in build_branch("slow").describe().items()
                                                             if k != "n_params"})


def test_the_suite_trains_a_perceive_plan_slow_branch_and_the_adapter_plans_with_it(tmp_path):
    from asscg.adapters.navsim_like.adapter import NavsimAdapter
    from asscg.adapters.navsim_like.suite import store_of, train_branches
    from asscg.core.suite import suite_factory

    from .conftest import tiny_options, tiny_store

    store = tiny_store(tmp_path / "store")
    o = suite_factory("navsim_like").load_options(tiny_options(tmp_path / "store", slow_kind="perceive_plan"))
    stems = train_branches(o, store_of(o), tmp_path / "branches")
    adapter = NavsimAdapter(tmp_path / "branches")
    assert adapter.slow.kind == "perceive_plan" and stems["slow"] == tmp_path / "branches" / "slow"
    scene = next(iter(store.load("navtest").values()))
    assert adapter.run_slow(scene).shape == (8, 3)
    # a branches folder holding the other kind of slow branch is refused, naming the option
    vit = suite_factory("navsim_like").load_options(tiny_options(tmp_path / "store"))
    with pytest.raises(ValueError, match="is a 'perceive_plan' slow branch, the options ask for slow_kind 'vit'"):
        train_branches(vit, store_of(vit), tmp_path / "branches")
    with pytest.raises(Exception, match="benchmark.options.slow_kind"):
        suite_factory("navsim_like").load_options({"slow_kind": "lidar"})
