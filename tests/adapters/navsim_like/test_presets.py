"""The navsim_like presets: splits never share a rollout seed, and the gate's split follows ``val_t0_frames``."""

import pytest

from asscg.adapters.navsim_like.run import PRESETS, splits


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_splits_use_disjoint_rollout_seeds(name):
    seeds = {s.name: set(range(s.seed0, s.seed0 + s.n_seeds)) for s in splits(PRESETS[name])}
    assert set(seeds) == {"navtrain", "navval", "navtest"}
    assert not seeds["navtrain"] & seeds["navval"]
    assert not seeds["navtrain"] & seeds["navtest"]
    assert not seeds["navval"] & seeds["navtest"]


def test_full_gate_split_takes_fewer_snapshots_of_more_rollouts():
    by = {s.name: s for s in splits(PRESETS["full"])}
    val, test = by["navval"], by["navtest"]
    assert val.t0_frames == PRESETS["full"].val_t0_frames
    assert val.n_seeds > test.n_seeds and len(val.t0_frames) < len(test.t0_frames)
    assert all(10 <= t <= 100 for t in val.t0_frames)  # inside the rollout's logged window
