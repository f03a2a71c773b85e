"""The navsim_like suite: typed options, the benchmark's caches (a memoised score is the score; copies share the
caches), the reference planners as one-shot adapters, and navhard."""

import copy

import numpy as np
import pytest

from asscg.adapters.navsim_like.adapter import NavsimLikeBenchmark
from asscg.adapters.navsim_like.options import NavsimLikeOptions
from asscg.adapters.navsim_like.store import SceneStore
from asscg.adapters.navsim_like.suite import ensure_navhard
from asscg.core.actions import BINARY_SPACE
from asscg.core.config import ConfigError
from asscg.core.policies import make_policy
from asscg.core.runner import run_episode
from asscg.core.suite import make_adapter, make_suite, suite_factory

from .conftest import straight, tiny_options, tiny_store


@pytest.mark.parametrize("key,value", [("train_seeds", 0), ("t0_frames", [5]), ("val_t0_frames", []),
                                       ("head", "gru"), ("navhard_fraction", 0.0), ("types", ["no_such_type"]),
                                       ("nope", 1)])
def test_bad_options_name_their_key(key, value):
    with pytest.raises(ConfigError, match=f"benchmark.options.{key}"):
        suite_factory("navsim_like").load_options({key: value})


def test_defaults_are_the_quick_preset():
    o = NavsimLikeOptions()
    assert (o.train_seeds, o.val_seeds, o.test_seeds, o.t0_frames) == (6, 2, 2, tuple(range(10, 101, 10)))
    assert o.scene_root is None and o.branches_dir is None and not o.consistency_cue


def test_memoised_score_is_the_score_and_copies_share_the_caches(tmp_path):
    store = tiny_store(tmp_path)
    bench = NavsimLikeBenchmark(store)
    sc = bench.scenes("navtest")[1]
    scene = bench.load(sc)
    poses = straight(10.0)
    first = bench.score(scene, poses)
    fresh = bench.score_many(scene, poses)[0]
    assert first.score == float(fresh.score[1]) and first.components == fresh.row(1)
    first.components["nc"] = -1.0  # a caller's change does not reach the cache
    again = copy.deepcopy(bench).score(scene, poses.copy())
    assert again.score == first.score and again.components["nc"] == fresh.row(1)["nc"]
    assert copy.deepcopy(bench) is bench and len(bench._scores) == 1
    bench.score(scene, straight(5.0))
    assert len(bench._scores) == 2  # keyed by the trajectory, not only the scene


def test_a_worker_loads_the_split_of_its_first_scene(tmp_path):
    tiny_store(tmp_path)
    sc = NavsimLikeBenchmark(SceneStore(tmp_path)).scenes("navval")[0]
    assert NavsimLikeBenchmark(SceneStore(tmp_path)).load(sc).scene_id == sc.scene_id


def test_planners_run_alone_and_navhard_is_the_hardest_share(tmp_path):
    tiny_store(tmp_path)
    opts = tiny_options(tmp_path)
    suite = make_suite("navsim_like", opts)
    ensure_navhard(suite_factory("navsim_like").load_options(opts), suite.benchmark.inner)
    (hard,) = suite.benchmark.scenarios("navhard")  # round(0.33 * 2) = 1 of the 2 navtest scenes
    scores = {}
    for name in ("pdm_closed", "constant_velocity", "expert_log"):
        adapter, privileged = make_adapter("navsim_like", opts, f"planner:{name}")
        assert privileged == (name != "constant_velocity")
        ep = run_episode(suite.benchmark, adapter, make_policy("never", space=BINARY_SPACE), hard, space=BINARY_SPACE)
        assert not ep.failed and ep.frames[0].encode_s > 0.0
        scores[name] = ep.score
    assert scores["pdm_closed"] == pytest.approx(100.0)  # PDM-Closed is its own EP reference
    test = suite.benchmark.scenarios("navtest")
    pdm = {s.scene_id: suite.benchmark.inner.score(suite.benchmark.inner.load(s),
                                                   suite.benchmark.inner.reference(suite.benchmark.inner.load(s))[1]).score
           for s in test}
    assert pdm[hard.scene_id] == min(pdm.values())
    assert np.isfinite(list(pdm.values())).all()
