"""The built-in driving LM in process: an ordinary checkpoint directory (safetensors, config, tokenizer with its
chat template) that the local backend loads offline and that answers a scene in the grammar."""

import json

import numpy as np
import pytest
from _helpers import run_frames

pytest.importorskip("transformers")

from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter  # noqa: E402
from asscg.adapters.nuplan_like.fastslow.slow_planner import GUIDANCE_DIM  # noqa: E402
from asscg.adapters.nuplan_like.llm.grammar import parse_answer  # noqa: E402
from asscg.adapters.nuplan_like.llm.planner import DRIVING_LM_DIR, LanguageSlowPlanner  # noqa: E402
from asscg.adapters.nuplan_like.world.observation import build_observation  # noqa: E402


def test_driving_lm_checkpoint_is_a_standard_directory_and_answers_in_the_grammar():
    files = {p.name for p in DRIVING_LM_DIR.iterdir()}
    assert {"config.json", "model.safetensors", "tokenizer.json", "tokenizer_config.json"} <= files
    assert not any(name.endswith((".bin", ".pt", ".pkl")) for name in files)  # nothing to unpickle
    assert json.loads((DRIVING_LM_DIR / "config.json").read_text())["model_type"] == "gpt2"
    meta = json.loads((DRIVING_LM_DIR / "asscg_driving_lm.json").read_text())
    assert 0.0 <= meta["figures"]["val"]["parse_rate"] <= 1.0
    ad = FastSlowAdapter(weights=None, slow_planner={"kind": "language"})  # default: the driving LM, in process
    assert isinstance(ad.slow, LanguageSlowPlanner)
    obs = build_observation(run_frames("stopping_with_lead", 1, "idm", frames=3))
    g = ad.query_slow(obs, ad.encode(obs))
    assert g.latent.shape == (GUIDANCE_DIM,) and np.isfinite(g.latent).all() and g.compute_s > 0
    ans = parse_answer(g.intent, ad.slow.rollout.lane_targets(obs))
    assert g.latent[["route", "hold", "left", "right"].index(ans.lane)] == 1.0
    assert ad.slow.last.text and ad.slow.last.backend_s > 0


def test_schema_constrained_decoding_keeps_the_answer_in_the_grammar():
    """Under the answer schema the driving LM can only write a valid answer, with a lane from the targets given,
    even one it would not choose; the free answer to the same prompt may differ."""
    from asscg.adapters.nuplan_like.llm.grammar import answer_schema
    from asscg.adapters.nuplan_like.llm.prompt import render_prompt
    from asscg.llm.local_lm import LocalCausalLM

    obs = build_observation(run_frames("stopping_with_lead", 1, "idm", frames=3))
    lm = LocalCausalLM(DRIVING_LM_DIR)
    from asscg.adapters.nuplan_like.fastslow.slow_planner import LaneSummary

    lanes = {"route": LaneSummary(0.0, 60.0, 8.0, "none"), "right": LaneSummary(-4.0, 70.0, 9.0, "close")}
    msgs = [{"role": "user", "content": render_prompt(obs, lanes)}]
    for targets in (("route", "right"), ("right",)):
        gen = lm.generate(msgs, 64, schema=answer_schema(targets))
        assert parse_answer(gen.text, targets).lane in targets and gen.finish_reason == "stop"
    assert parse_answer(lm.generate(msgs, 64, schema=answer_schema(("right",))).text).lane == "right"


def test_adapter_with_the_driving_lm_deep_copies_for_lockstep_rollouts():
    """A scene's lockstep behaviour rollouts deep-copy (benchmark, adapter); the loaded LM (and its lock) is shared
    by the copies, which answer the same scene the same way."""
    import copy

    ad = FastSlowAdapter(weights=None, slow_planner={"kind": "language"})
    twin = copy.deepcopy(ad)
    assert twin is not ad and twin.slow is not ad.slow and twin.slow.backend.lm is ad.slow.backend.lm
    obs = build_observation(run_frames("stopping_with_lead", 1, "idm", frames=3))
    assert twin.query_slow(obs, twin.encode(obs)).intent == ad.query_slow(obs, ad.encode(obs)).intent


def test_served_backend_is_shared_by_deep_copies():
    import copy

    pytest.importorskip("openai")
    from asscg.llm.backends import OpenAIChatBackend
    from asscg.llm.config import BackendConfig

    backend = OpenAIChatBackend(BackendConfig(kind="openai", base_url="http://127.0.0.1:9/v1", check_at_start=False))
    holder = {"backend": backend, "state": [1]}
    twin = copy.deepcopy(holder)
    assert twin["backend"] is backend and twin["state"] is not holder["state"]
