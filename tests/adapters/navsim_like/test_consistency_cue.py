"""The fast branch's plan-consistency cue: the plan from the history frame 0.5 s earlier, moved into the t0 frame
and shifted by one pose, is compared with the plan at t0."""

import types

import numpy as np
import pytest
import torch

from asscg.adapters.navsim_like.adapter import STATUS_DIM, TRAJ_DIM, NavsimAdapter
from asscg.adapters.navsim_like.camera import CameraConfig, Renderer
from tests.adapters.navsim_like.conftest import make_scene, straight


class ConstantPlan(torch.nn.Module):
    """A 'fast branch' that plans 10 m/s straight ahead in its own frame, whatever it sees."""

    cfg = types.SimpleNamespace(frames=1, img_w=64, img_h=32, embed=4)

    def forward(self, images, status):
        b = images.shape[0]
        return torch.as_tensor(straight(10.0))[None].repeat(b, 1, 1).float(), torch.zeros(b, 3, 4)


def adapter(consistency=True) -> NavsimAdapter:
    ad = NavsimAdapter.__new__(NavsimAdapter)
    ad.fast = ConstantPlan()
    ad.token_dim, ad.consistency = 4, consistency
    ad.r_fast = Renderer(CameraConfig(64, 32))
    return ad


def test_plan_that_the_ego_followed_is_consistent():
    scene = make_scene(speed=10.0)  # the ego drove 10 m/s straight: 0.5 s ago it was 5 m back
    poses = straight(10.0)
    assert adapter().plan_consistency(scene, poses) == pytest.approx(0.0, abs=1e-6)


def test_plan_that_jumped_is_not():
    scene = make_scene(speed=10.0)
    scene.ego_history[:] = 0.0  # the ego stood still: the earlier plan now runs one step (5 m) ahead
    assert adapter().plan_consistency(scene, straight(10.0)) == pytest.approx(5.0, abs=1e-6)


def test_cue_vector_layout():
    scene = make_scene(speed=10.0)
    ad = adapter()
    ad._run = lambda model, renderer, sc: (straight(10.0), np.zeros((3, 4), np.float32))
    _, _, cues = ad.run_fast(scene)
    assert cues.vector.shape == (ad.cue_dim,) == (TRAJ_DIM + STATUS_DIM + 1,)
    assert cues.vector[-1] == pytest.approx(0.0, abs=1e-6)  # log1p(0 m)
    plain = adapter(consistency=False)
    plain._run = ad._run
    assert plain.run_fast(scene)[2].vector.shape == (TRAJ_DIM + STATUS_DIM,)

