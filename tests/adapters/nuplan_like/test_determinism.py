"""Determinism: the same scenes and planner give bit-identical ``results.json`` rows (timing fields excluded) in
two separate processes, each computing its expert rollouts from an empty cache, and under the ``local`` and the
``ray`` executors. Also: ``--save-episodes`` files re-score to the stored score.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asscg.core.protocols import Scenario
from asscg.core.report import strip_timing

REPO = Path(__file__).resolve().parents[3]
ASSCG = str(Path(sys.executable).with_name("asscg"))
# Two short, cheap scenes of two types (a long vehicle ahead; a signalised intersection with cross traffic).
SCENES = [("behind_long_vehicle", 20001), ("starting_straight_traffic_light_intersection_traversal", 20001)]


def _manifest(tmp_path):
    from asscg.adapters.nuplan_like.manifests import write_manifest

    scenes = [Scenario(f"{t}/{s}", t, s, "det") for t, s in SCENES]
    return write_manifest(tmp_path / "det.json", "det", scenes)


def _eval(tmp_path, manifest, name, executor):
    out, cache = tmp_path / name, tmp_path / f"cache_{name}"
    env = {**os.environ, "ASSCG_CACHE": str(cache)}
    cmd = [ASSCG, "eval", "--benchmark", "nuplan_like", "--planner", "idm", "--policy", "", "--learned", "",
           "--manifest", str(manifest), "--out", str(out), "--executor", executor, "workers=1"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    rows = json.loads((out / "results.json").read_text())["rows"]
    experts = sorted((cache / "nuplan_like" / "expert").rglob("*.npz"))
    return [strip_timing(r) for r in rows], experts


def _same_npz(a, b):
    with np.load(a) as za, np.load(b) as zb:
        assert sorted(za.files) == sorted(zb.files)
        for k in za.files:
            assert za[k].tobytes() == zb[k].tobytes(), (a.name, k)


_CHILD = """
import json, sys
from asscg.adapters.nuplan_like.tools.splits import evaluate_scene
print(json.dumps(evaluate_scene(sys.argv[1], int(sys.argv[2]), "idm", cache_dir=sys.argv[3]), sort_keys=True))
"""


def test_two_processes_bit_identical_from_empty_caches(tmp_path):
    """Fast check (default selection): one scene in this process and in a fresh child process, each computing
    the expert rollout from its own empty cache: identical score rows and identical cached expert arrays."""
    from asscg.adapters.nuplan_like.tools.splits import evaluate_scene

    stype, seed = SCENES[0]
    here = json.dumps(evaluate_scene(stype, seed, "idm", cache_dir=str(tmp_path / "a")), sort_keys=True)
    proc = subprocess.run([sys.executable, "-c", _CHILD, stype, str(seed), str(tmp_path / "b")], cwd=REPO,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert proc.stdout.strip().splitlines()[-1] == here
    (a,), (b,) = sorted((tmp_path / "a").rglob("*.npz")), sorted((tmp_path / "b").rglob("*.npz"))
    _same_npz(a, b)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_two_processes_and_local_vs_ray_bit_identical(tmp_path):
    """The CLI end to end (about 1-3 minutes: two `asscg eval` processes, one starting Ray)."""
    pytest.importorskip("ray")
    manifest = _manifest(tmp_path)
    rows_local, experts_local = _eval(tmp_path, manifest, "local", "local")
    rows_ray, experts_ray = _eval(tmp_path, manifest, "ray", "ray")
    assert rows_local[0]["n_scenes"] == 2 and set(rows_local[0]["per_type"]) == {t for t, _ in SCENES}
    # json round trip: the rows as they are written, floats compared exactly
    assert json.dumps(rows_local, sort_keys=True) == json.dumps(rows_ray, sort_keys=True)
    assert [p.name for p in experts_local] == [p.name for p in experts_ray] and len(experts_local) == 2
    for a, b in zip(experts_local, experts_ray):
        _same_npz(a, b)


def test_saved_episode_rescores_to_its_score(tmp_path):
    import pyarrow.parquet as pq

    from asscg.adapters.nuplan_like.episode_file import read_episode
    from asscg.adapters.nuplan_like.metrics import METRIC_VERSION
    from asscg.adapters.nuplan_like.tools.episodes import rescore_episode
    from asscg.core.policies import make_policy
    from asscg.core.stepper import EpisodeStepper, run_stepper
    from asscg.core.suite import make_suite

    suite = make_suite("nuplan_like")
    adapter, _ = suite.planners["idm"]()
    sc = Scenario("behind_long_vehicle/20001", "behind_long_vehicle", 20001, "det")
    bench = suite.benchmark
    ep = run_stepper(EpisodeStepper(bench, adapter, sc, policy_name="idm").start(), make_policy("never"))
    result = ep.result
    path = bench.save_episode(ep, tmp_path / "episodes")
    assert path.name == "behind_long_vehicle__20001__idm__0.parquet"
    table, meta = read_episode(path)
    # frames -20..150 recorded; the history scored is the 150 states at planner calls (frame 150 is not in it)
    scored = table.column("scored").to_numpy()
    frames = table.column("frame").to_numpy()
    assert table.num_rows == 171 and int(np.sum(scored)) == 150 == meta["n_frames_scored"]
    assert frames[scored].min() == 0 and frames[scored].max() == 149 and not scored[frames == 150].any()
    assert meta["metric_version"] == METRIC_VERSION and meta["schema_version"] == 2
    assert meta["score"] == result.score and meta["recomputed"]["score"] == result.score
    last = table.slice(table.num_rows - 1).to_pylist()[0]
    for key in ("ttc", "lim", "comf", "coll", "drivable", "direct", "prog"):
        assert last[f"metric_{key}"] == pytest.approx(float(np.asarray(result.per_frame[key])[-1]))
    assert len(last["agents"]) == len(bench.world.agents) and last["agents"][0]["class"] in (
        "vehicle", "pedestrian", "bicycle", "static")
    assert rescore_episode(path) == result.score
    # a file of the earlier conventions is refused, not silently scored differently
    old = tmp_path / "old.parquet"
    pq.write_table(table.replace_schema_metadata({b"asscg": json.dumps({**meta, "metric_version": "nm-1"})}), old)
    with pytest.raises(ValueError, match="metric_version 'nm-1'"):
        rescore_episode(old)


def test_failed_episode_without_world_is_written_not_dropped(tmp_path):
    from asscg.adapters.nuplan_like.benchmark import NuplanLikeBenchmark
    from asscg.adapters.nuplan_like.episode_file import read_episode, save_episode
    from asscg.core.protocols import ScoreBreakdown
    from asscg.core.records import EpisodeRecord

    ep = EpisodeRecord("parking/1/idm/0", "parking/1", "parking", "det", "idm", 0, 0)
    ep.result = ScoreBreakdown(0.0, {}, True, "UnknownScenarioType: unknown scenario type 'parking'")
    path = save_episode(NuplanLikeBenchmark(), ep, tmp_path)
    table, meta = read_episode(path)
    assert path.name == "parking__1__idm__0.parquet" and table.num_rows == 0
    assert meta["failed"] and "parking" in meta["reason"] and meta["scene_id"] == "parking/1"
