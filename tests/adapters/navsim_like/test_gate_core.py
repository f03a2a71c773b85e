"""The navsim_like gate through the core: one-shot scenes as one-frame episodes (labels, rewards), and the quick
preset's gate, SFT and GRPO settings learning "slow where it helps" in the one pipeline."""

from dataclasses import dataclass

import numpy as np
import pytest

from asscg.core.actions import BINARY_SPACE
from asscg.core.oneshot import OneShotEpisodeAdapter, OneShotEpisodes
from asscg.core.policies import make_policy
from asscg.core.protocols import GateCues, Scenario, SceneTokens, ScoreBreakdown, Suite, SuiteKind, SuiteSplits
from asscg.core.runner import episode_arrays, run_episode
from asscg.core.suite import SuiteFactory
from asscg.core.train.sft import best_schedule_labels, label_mask

CUE_DIM = 32  # [fast trajectory (24, through the gate's MLP), ego status (8)], as NavsimAdapter's


@dataclass(frozen=True)
class ToyScene:
    scene_id: str
    tokens: np.ndarray
    cues: np.ndarray
    fast: float
    slow: float


class ToyBenchmark:
    """Scenes where the cue says whether the slow branch helps (90 vs 60) or hurts (40 vs 60)."""

    name = "toy_oneshot"

    def __init__(self, n: int = 40):
        self._scenes = {}
        for split, seed in (("train", 0), ("test", 1)):
            rng = np.random.default_rng(seed)
            for i in range(n):
                helps = i % 2 == 0
                cues = np.zeros(CUE_DIM, np.float32)
                cues[3] = 1.0 if helps else -1.0
                sid = f"{split}/{i}"
                self._scenes[sid] = (split, ToyScene(sid, rng.normal(size=(3, 4)).astype(np.float32), cues, 60.0,
                                                     90.0 if helps else 40.0))

    def scenes(self, split):
        return [Scenario(sid, "toy", 0, split) for sid, (sp, _) in self._scenes.items() if sp == split]

    def load(self, scenario):
        return self._scenes[scenario.scene_id][1]

    def score(self, scene, trajectory):
        return ScoreBreakdown(scene.slow if trajectory == "slow" else scene.fast, {"pdms": 1.0})


class ToyBranches:
    name, token_dim, cue_dim = "toy_branches", 4, CUE_DIM

    def run_fast(self, scene):
        return "fast", SceneTokens(scene.tokens, np.ones(len(scene.tokens), bool)), GateCues(scene.cues)

    def run_slow(self, scene):
        return "slow"


@dataclass(frozen=True)
class ToyOptions:
    n: int = 40


def build_toy(o: ToyOptions) -> Suite:
    bench = ToyBenchmark(o.n)
    return Suite(name="toy_oneshot", kind=SuiteKind.ONE_SHOT, space=BINARY_SPACE, benchmark=OneShotEpisodes(bench),
                 make_adapter=lambda: OneShotEpisodeAdapter(ToyBranches()),
                 splits=SuiteSplits(train="train", val="train", test="test"))


TOY = SuiteFactory("toy_oneshot", ToyOptions, build_toy)


def test_single_frame_episode_keeps_its_label_and_settles_its_score():
    suite = build_toy(ToyOptions(2))
    adapter = suite.make_adapter()
    scene = suite.benchmark.scenarios("train")[0]  # slow helps: 90 vs 60
    eps = [run_episode(suite.benchmark, adapter, make_policy(p, space=BINARY_SPACE), scene, space=BINARY_SPACE,
                       keep_features=True) for p in ("always", "never")]
    arrays = [episode_arrays(suite.benchmark, ep) for ep in eps]
    (label,) = best_schedule_labels(arrays, BINARY_SPACE.costly)
    assert label.policy == "always" and label.action.tolist() == [int(BINARY_SPACE.costly)]
    assert label_mask(label).tolist() == [True]
    assert label.terminal == pytest.approx(0.9) and label.potentials.tolist() == [0.0, 0.0]
    assert eps[1].frames[0].slow_s == 0.0 and eps[0].frames[0].slow_s > 0.0


@pytest.mark.slow  # the pipeline with the quick preset's gate settings on 80 toy scenes (about 20 s on an idle core)
def test_preset_gate_learns_slow_where_it_helps(tmp_path):
    from asscg.core.config import deep_merge, from_dict, parse_overrides, read_yaml
    from asscg.core.pipeline import PipelineConfig, run_pipeline

    preset = {k: v for k, v in read_yaml("configs/navsim_like/quick.yaml").items() if k != "benchmark"}
    cfg = from_dict(PipelineConfig, deep_merge(preset, parse_overrides([
        f"benchmark.name={__name__}:TOY", "executor=serial", "rl.lambda_call=0.01", "train.rounds=2", "rl.epochs=4",
        "sft.epochs=30", "eval.split=test", "eval.planners=[]", "eval.also_splits=[]"])))
    res = run_pipeline(cfg, tmp_path)
    rows = {r["policy"]: r for r in res["rows"]}
    assert rows["oracle"]["score"] == pytest.approx(75.0)  # slow on the helping half: (90 + 60) / 2
    for row in ("sft", "sft_grpo"):
        assert rows[row]["score"] > 73.0 and 0.4 < rows[row]["query_rate"] < 0.6, rows[row]
    assert rows["never"]["score"] == 60.0 and rows["always"]["score"] == 65.0
