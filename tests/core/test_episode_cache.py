"""The evaluation episode cache: exact round trip, keys that name the configuration, failures retried."""

import dataclasses

import numpy as np
import pytest

from asscg.core.episode_cache import EpisodeCache, task_key
from asscg.core.protocols import Scenario, ScoreBreakdown
from asscg.core.records import EpisodeRecord, FrameRecord
from asscg.core.tasks import EpisodeTask, PolicySpec, SuiteRef


def _episode(score=71.5, failed=False, scene="calm/1"):
    frames = [FrameRecord(frame=t, proposed=t % 3, action=t % 3, forced="empty_buffer" if t == 0 else "",
                          used="fresh", guidance_age=t % 2, intent=f"lane {t}", slow_compute_s=0.01 * t,
                          probs=(0.2, 0.3, 0.5), frame_s=0.004, components={"ttc": 1.0 - 0.1 * t},
                          signals={"difficulty": 0.25}) for t in range(3)]
    return EpisodeRecord(f"{scene}/every_5/0", scene, "calm", "test", "every_5", 0, 7, frames,
                         ScoreBreakdown(0.0 if failed else score, {"ttc": 0.8}, failed, "boom" if failed else ""),
                         {"slow_mode": "sync"})


def test_round_trip_is_exact_and_resumes_from_disk(tmp_path):
    cache = EpisodeCache(tmp_path / "c")
    ep = _episode()
    assert cache.put([("k1", ep), ("k2", _episode(failed=True))]) == 1  # a failure is retried, not stored
    assert "k1" in cache and "k2" not in cache
    again = EpisodeCache(tmp_path / "c")  # another process, later
    assert len(again) == 1 and again.get("k1") == ep
    assert again.put([("k1", ep)]) == 0  # already there: no new part
    assert len(list((tmp_path / "c").glob("part-*.parquet"))) == 1


def test_episodes_with_features_are_refused(tmp_path):
    ep = _episode()
    ep.frames[1] = dataclasses.replace(ep.frames[1], tokens=np.zeros((2, 2), np.float32))
    with pytest.raises(ValueError, match="frame 1 keeps feature array 'tokens'"):
        EpisodeCache(tmp_path).put([("k", ep)])


def test_key_names_task_and_context(tmp_path):
    ref = SuiteRef("synthetic", {"n_test": 4}, None, {})
    task = EpisodeTask(ref, PolicySpec("fixed", "every_5"), Scenario("calm/1", "calm", 1, "test"), 0, 0)
    assert task_key(task) == task_key(dataclasses.replace(task))
    others = [dataclasses.replace(task, seed=1), dataclasses.replace(task, runtime={"max_reuse_age": 9}),
              dataclasses.replace(task, policy=PolicySpec("fixed", "every_3")),
              dataclasses.replace(task, suite=SuiteRef("synthetic", {"n_test": 5}, None, {}))]
    keys = {task_key(t) for t in others} | {task_key(task), task_key(task, {"assets": {"w": "abc"}})}
    assert len(keys) == 6
