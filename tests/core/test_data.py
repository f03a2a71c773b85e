"""Rollout logs: round trip, atomic shards, resume without loss or duplication, and each bad-input case."""

from __future__ import annotations

import json

import numpy as np
import pytest

from asscg.core.data import (
    MANIFEST,
    SCHEMA_VERSION,
    DataError,
    RolloutWriter,
    completed_episode_ids,
    read_episodes,
    read_table,
    verify_log,
    write_table,
)
from asscg.core.records import EpisodeArrays

N, D, G, C = 5, 3, 4, 2


def make_episode(i: int, T: int | None = None, cue_dim: int = C) -> EpisodeArrays:
    rng = np.random.default_rng(i)
    T = T or 3 + i % 4
    return EpisodeArrays(
        episode_id=f"scene{i // 2}/policy/{i % 2}",
        scene_id=f"scene{i // 2}",
        scenario_type="drift" if i % 3 else "calm",
        split="train",
        policy="policy",
        rollout=i % 2,
        seed=1000 + i,
        score=float(rng.uniform(0, 100)),
        failed=bool(i % 5 == 4),
        tokens=rng.normal(size=(T, N, D)).astype(np.float32),
        mask=rng.random((T, N)) > 0.3,
        buffer=rng.normal(size=(T, G)).astype(np.float32),
        dt=np.arange(T, dtype=np.int32),
        cues=rng.normal(size=(T, cue_dim)).astype(np.float32),
        action=rng.integers(0, 3, T),
        proposed=rng.integers(0, 3, T),
        forced=rng.random(T) > 0.5,
        log_prob=-rng.random(T).astype(np.float32),
        h_norm=rng.random(T).astype(np.float32),
        temperature=rng.uniform(0.9, 1.6, T).astype(np.float32),
        epsilon=rng.uniform(0.02, 0.12, T).astype(np.float32),
        components={"progress": rng.random(T).astype(np.float32), "comfort": rng.random(T).astype(np.float32)},
        potentials=rng.random(T + 1).astype(np.float32),
        terminal=float(rng.random()),
        score_components={"progress": 0.5, "comfort": 1.0},
        slow_compute_s=rng.random(T).astype(np.float32),
        intent=tuple(f"intent {i}.{t}" if t % 2 == 0 else "" for t in range(T)),
    )


def assert_episode_close(got: EpisodeArrays, want: EpisodeArrays) -> None:
    for name in ("episode_id", "scene_id", "scenario_type", "split", "policy", "rollout", "seed", "failed"):
        assert getattr(got, name) == getattr(want, name), name
    assert got.score == want.score and got.terminal == want.terminal
    assert got.score_components == want.score_components
    for name in ("tokens", "buffer", "cues"):  # stored as float16
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == np.float32 and a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3, err_msg=name)
    assert got.intent == want.intent
    for name in ("mask", "dt", "action", "proposed", "forced", "log_prob", "h_norm", "temperature", "epsilon",
                 "slow_compute_s"):
        a, b = getattr(got, name), getattr(want, name)
        assert a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(got.potentials, want.potentials)
    assert got.components.keys() == want.components.keys()
    for k in want.components:
        np.testing.assert_array_equal(got.components[k], want.components[k])


def write_log(log_dir, ids, shard_episodes=2):
    with RolloutWriter(log_dir, shard_episodes=shard_episodes) as w:
        for i in ids:
            w.add(make_episode(i))


def test_round_trip_and_manifest(tmp_path):
    episodes = [make_episode(i) for i in range(5)]
    with RolloutWriter(tmp_path, shard_episodes=2) as w:
        for ep in episodes:
            assert w.add(ep)
    got = read_episodes(tmp_path)
    assert [e.episode_id for e in got] == [e.episode_id for e in episodes]
    for a, b in zip(got, episodes):
        assert_episode_close(a, b)

    manifest = json.loads((tmp_path / MANIFEST).read_text())
    assert manifest["schema_version"] == SCHEMA_VERSION
    assert manifest["shapes"] == {"N": N, "D": D, "G": G, "C": C}
    assert manifest["component_names"] == ["comfort", "progress"]
    assert [s["n_episodes"] for s in manifest["shards"]] == [2, 2, 1]
    assert manifest["n_episodes"] == 5 and manifest["n_rows"] == sum(e.n_frames for e in episodes)
    report = verify_log(tmp_path)
    assert (report.n_shards, report.n_episodes, report.unlisted, report.orphan_tmp) == (3, 5, [], [])


def test_zero_width_cues_round_trip(tmp_path):
    ep = make_episode(0, cue_dim=0)
    write = RolloutWriter(tmp_path)
    write.add(ep)
    write.close()
    (got,) = read_episodes(tmp_path)
    assert got.cues.shape == (ep.n_frames, 0)
    assert_episode_close(got, ep)


def test_resume_after_kill_no_duplicates_nothing_lost(tmp_path):
    write_log(tmp_path, range(4))  # two complete shards
    # A killed writer: one more shard renamed into place but never listed, plus an orphan temp file.
    killed = RolloutWriter(tmp_path / "other", shard_episodes=2)
    killed.add(make_episode(4))
    killed.add(make_episode(5))
    (tmp_path / "other" / "shard-00000.parquet").rename(tmp_path / "shard-00002.parquet")
    (tmp_path / ".shard-00003.parquet.abc123.tmp").write_bytes(b"half a shard")
    assert verify_log(tmp_path).unlisted == ["shard-00002.parquet"]
    assert completed_episode_ids(tmp_path) == {make_episode(i).episode_id for i in range(4)}

    with RolloutWriter(tmp_path, shard_episodes=2) as w:  # resume: overlapping + new episodes
        added = [w.add(make_episode(i)) for i in range(2, 8)]
        assert w.n_skipped == 2
    assert added == [False, False, True, True, True, True]
    ids = [e.episode_id for e in read_episodes(tmp_path)]
    assert ids == [make_episode(i).episode_id for i in range(8)]
    assert len(ids) == len(set(ids))
    report = verify_log(tmp_path)
    assert report.orphan_tmp == [] and report.unlisted == ["shard-00002.parquet"]  # never overwritten


def test_duplicate_refused_without_skip(tmp_path):
    write_log(tmp_path, range(2))
    w = RolloutWriter(tmp_path, skip_existing=False)
    with pytest.raises(DataError, match="already in the log"):
        w.add(make_episode(1))


def test_episode_of_other_shape_refused(tmp_path):
    w = RolloutWriter(tmp_path)
    w.add(make_episode(0))
    bad = make_episode(1)
    bad.tokens = bad.tokens[:, :, :2]
    with pytest.raises(ValueError, match=r"episode scene0/policy/1: tokens has shape"):
        w.add(bad)


def test_truncated_shard_names_file(tmp_path):
    write_log(tmp_path, range(4))
    shard = tmp_path / "shard-00001.parquet"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"shard-00001\.parquet: checksum mismatch"):
        read_episodes(tmp_path)
    with pytest.raises(DataError, match=r"shard-00001\.parquet: unreadable"):
        read_episodes(tmp_path, verify=False)
    with pytest.raises(DataError, match=r"shard-00001\.parquet"):
        verify_log(tmp_path)


def test_bit_flipped_shard_checksum(tmp_path):
    write_log(tmp_path, range(2))
    shard = tmp_path / "shard-00000.parquet"
    data = bytearray(shard.read_bytes())
    data[len(data) // 3] ^= 0x01
    shard.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"shard-00000\.parquet: checksum mismatch"):
        verify_log(tmp_path)


def test_missing_listed_shard(tmp_path):
    write_log(tmp_path, range(2))
    (tmp_path / "shard-00000.parquet").unlink()
    with pytest.raises(DataError, match=r"shard-00000\.parquet: shard listed in the manifest is missing"):
        read_episodes(tmp_path)


def test_manifest_other_schema_version(tmp_path):
    write_log(tmp_path, range(2))
    path = tmp_path / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["schema_version"] = SCHEMA_VERSION + 1
    path.write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=rf"manifest\.json: field 'schema_version' is {SCHEMA_VERSION + 1}"):
        read_episodes(tmp_path)
    with pytest.raises(DataError, match="schema_version"):
        RolloutWriter(tmp_path)  # a writer must not append to a log it cannot read


def test_manifest_malformed(tmp_path):
    write_log(tmp_path, range(2))
    path = tmp_path / MANIFEST
    path.write_text('{"schema_version": 1, "shapes": ')
    with pytest.raises(DataError, match=r"manifest\.json: malformed JSON"):
        completed_episode_ids(tmp_path)
    path.write_text(json.dumps({"schema_version": 1}))
    with pytest.raises(DataError, match=r"manifest\.json: missing field 'shapes'"):
        read_episodes(tmp_path)


def test_no_manifest(tmp_path):
    assert completed_episode_ids(tmp_path / "nothing") == set()
    with pytest.raises(FileNotFoundError, match=r"manifest\.json"):
        read_episodes(tmp_path)


def test_plain_table_round_trip(tmp_path):
    rows = [
        {"scene_id": "s0", "K": 1, "score": 71.5, "actions": [0, 1, 1]},
        {"scene_id": "s1", "K": 5, "score": 40.0, "actions": [0]},
    ]
    path = write_table(tmp_path / "grid" / "results.parquet", rows)
    assert read_table(path) == rows
    assert [p.name for p in path.parent.iterdir()] == ["results.parquet"]  # no temp file left
    path.write_bytes(b"not parquet")
    with pytest.raises(DataError, match=r"results\.parquet: unreadable"):
        read_table(path)
