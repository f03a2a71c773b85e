"""Manifests: loading, max_per_type, and clear errors for malformed / mismatched / unknown content."""

import json
from pathlib import Path

import pytest

from asscg.adapters.nuplan_like.world.scenarios import GENERATOR_VERSION
from asscg.adapters.nuplan_like.manifests import ManifestError, load_manifest, seeds_split, write_manifest


def test_repository_manifests_load():
    train = load_manifest("train")
    assert len(train) == 14 * 60 and train[0].split == "train"
    assert len(load_manifest("train", max_per_type=2)) == 28
    assert len(load_manifest("val", max_per_type=1)) == 14


def _write(tmp_path, data, name="m.json"):
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


def _ok():
    return {"benchmark": "nuplan_like", "generator_version": GENERATOR_VERSION, "split": "mine",
            "scenes": [{"scene_id": "changing_lane/3", "scenario_type": "changing_lane", "seed": 3}]}


def test_roundtrip(tmp_path):
    p = write_manifest(tmp_path / "x.json", "mine", seeds_split(2))
    assert len(load_manifest(str(p))) == 28


def test_version_mismatch(tmp_path):
    d = _ok()
    d["generator_version"] = "nl-0"
    with pytest.raises(ManifestError, match="generator_version 'nl-0' differs"):
        load_manifest(str(_write(tmp_path, d)))


def test_malformed_json(tmp_path):
    p = _write(tmp_path, "{not json")
    with pytest.raises(ManifestError, match=str(p)):
        load_manifest(str(p))


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d.pop("scenes"), "scenes"),
    (lambda d: d["scenes"][0].update(seed="x"), "scenes[0].seed"),
    (lambda d: d["scenes"][0].pop("scene_id"), "scene_id"),
    (lambda d: d.update(benchmark="other"), "benchmark"),
])
def test_malformed_fields_are_named(tmp_path, mutate, field):
    d = _ok()
    mutate(d)
    p = _write(tmp_path, d)
    with pytest.raises(ManifestError) as exc:
        load_manifest(str(p))
    assert str(p) in str(exc.value) and field in str(exc.value)


def test_unknown_type_lists_valid(tmp_path):
    d = _ok()
    d["scenes"][0]["scenario_type"] = "parking"
    with pytest.raises(ManifestError) as exc:
        load_manifest(str(_write(tmp_path, d)))
    assert "scenes[0].scenario_type" in str(exc.value) and "stopping_with_lead" in str(exc.value)


def test_hard20_manifest_loads():
    data = json.loads((Path(__file__).resolve().parents[3] / "configs/nuplan_like/manifests/hard20.json").read_text())
    assert data["generator_version"] == GENERATOR_VERSION and data["pool_per_type"] >= 30
    scenes = load_manifest("hard20")
    assert len(scenes) == 14 * 20 and all(20000 <= s.seed < 20000 + data["pool_per_type"] for s in scenes)
    # per type: the selected scenes are the lowest idm scores of the pool
    for t in {s.scenario_type for s in scenes}:
        pool = sorted(v for k, v in data["pool_scores"].items() if k.split("/")[0] == t)
        chosen = sorted(data["pool_scores"][s.scene_id] for s in scenes if s.scenario_type == t)
        assert chosen == pool[:20]


def test_hard20_builder_is_incremental(tmp_path):
    from asscg.adapters.nuplan_like.tools.splits import build_hard20, pool_scores_path

    kw = dict(pool_per_type=2, keep=1, types=("stopping_with_lead",), out_dir=tmp_path, progress=False,
              cache_dir=str(tmp_path / "expert"))
    assert build_hard20(time_budget_s=-1.0, **kw) is None  # stopped before any scene
    path = build_hard20(**kw)
    data = json.loads(path.read_text())
    assert data["pool_per_type"] == 2 and len(data["scenes"]) == 1 and len(data["pool_scores"]) == 2
    lines = pool_scores_path("idm", str(tmp_path / "expert")).read_text().splitlines()
    assert len(lines) == 2
    build_hard20(**kw)  # everything cached: no new line
    assert len(pool_scores_path("idm", str(tmp_path / "expert")).read_text().splitlines()) == 2
