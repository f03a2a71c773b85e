"""The language-model slow planner's text interface: prompt rendering, answer grammar, and the answer encoded into
the deliberative planner's guidance latent (no language model needed)."""

import dataclasses
import json

import numpy as np
import pytest
from _helpers import run_frames

from asscg.adapters.nuplan_like.fastslow.slow_planner import GUIDANCE_DIM, LANES, DeliberativePlanner, encode_decision
from asscg.adapters.nuplan_like.llm.grammar import (ANSWER_SCHEMA, AnswerError, DrivingAnswer, answer_of_decision,
                                                    format_answer, parse_answer)
from asscg.adapters.nuplan_like.llm.planner import LanguageSlowPlanner, SlowPlannerSpec, make_slow_planner
from asscg.adapters.nuplan_like.llm.prompt import SYSTEM_PROMPT, messages, render_prompt
from asscg.adapters.nuplan_like.world.observation import build_observation
from asscg.llm.backends import ChatReply


@pytest.fixture(scope="module")
def scene():
    obs = build_observation(run_frames("waiting_for_pedestrian_to_cross", 1, "idm", frames=20))
    planner = DeliberativePlanner(budget=1)
    return obs, planner, planner.plan(obs)


def test_prompt_is_deterministic_compact_and_names_what_matters(scene):
    obs, planner, _ = scene
    targets = planner.lane_summaries(obs)
    assert tuple(targets) == planner.lane_targets(obs)
    text = render_prompt(obs, targets)
    assert text == render_prompt(obs, targets)  # a pure function of the observation and the lane summaries
    lines = text.splitlines()
    assert lines[0] == f"frame {obs.frame} t={obs.time_s:.1f}s"  # the scene, not the benchmark's label of it
    assert obs.scenario_type not in text
    assert lines[1].startswith(f"ego v={obs.ego.speed:.1f} ")
    assert lines[2].split()[1] == "route=+0" and [t.split("=")[0] for t in lines[2].split()[1:]] == list(targets)
    k = len(targets)
    heads = [ln.split()[0] for ln in lines[3:7 + k]]
    assert heads == ["route", "lights", "crosswalks"] + ["lane"] * k + ["agents"]
    # one line per target: its nearest vehicle ahead and behind (or none), as the planner's search sees the lanes
    for name, ln in zip(targets, lines[6:6 + k]):
        assert ln.startswith(f"lane {name} lead ") and " rear " in ln
        summary = targets[name]
        assert f" plan reach={round(summary.reach_m)} end={summary.end_speed:.1f} risk={summary.risk}" in ln
        assert (" yield reach=" in ln) == (summary.yield_reach_m is not None)
    n = int(lines[6 + k].split()[1])
    assert len(lines) == 7 + k + n and 0 < n <= 8
    assert any(ln.startswith("ped ") for ln in lines[7 + k:])  # the crossing pedestrians are in it
    assert "crosswalks s=" in text
    assert len(text) < 1000
    msgs = messages(obs, targets)
    assert msgs[0] == {"role": "system", "content": SYSTEM_PROMPT} and msgs[1]["content"] == text
    with pytest.raises(TypeError, match="lanes must map each lane target to its LaneSummary"):
        render_prompt(obs, tuple(targets))
    with pytest.raises(TypeError, match="lanes must map each lane target to its LaneSummary"):
        render_prompt(obs, planner.lane_target_offsets(obs))
    with pytest.raises(ValueError, match="lane risk must be one of .*route: 'maybe'"):
        render_prompt(obs, {"route": dataclasses.replace(targets["route"], risk="maybe")})


def test_lane_summaries_are_the_full_speed_candidates_of_the_planners_own_view(scene):
    """Each target's summary is the plan the search rolls out at speed factor 1 under the planner's (noisy)
    perception: the rollout of that key reaches as far and ends as fast; a yield plan exists exactly where
    crossing traffic occupies the corridor, and it does not reach further than going."""
    obs, planner, _ = scene
    summaries = planner.lane_summaries(obs)
    assert tuple(summaries) == planner.lane_targets(obs)
    assert {k: v.offset_m for k, v in summaries.items()} == planner.lane_target_offsets(obs)
    for lane, sm in summaries.items():
        dec = planner.rollout(obs, lane, 1.0, yields=False)
        assert sm.reach_m == pytest.approx(float(dec.s[-1])) and sm.end_speed == pytest.approx(float(dec.v[-1]))
        assert sm.risk in ("none", "close", "unsafe")
        if sm.yield_reach_m is not None:
            assert sm.yield_reach_m <= sm.reach_m + 1e-6 and sm.yield_risk in ("none", "close", "unsafe")
    # the pedestrians cross the route lane here: its yield plan is summarised
    assert summaries["route"].yield_reach_m is not None
    # another sensor-noise draw is another view: the summaries follow the planner's perception
    other = DeliberativePlanner(budget=1, noise_seed=3).lane_summaries(obs)
    assert tuple(other) == tuple(summaries)


def test_grammar_round_trip_and_clear_errors():
    ans = DrivingAnswer("left", 0.55, True, False, "slow down, yield")
    text = format_answer(ans)
    assert json.loads(text) == {"lane": "left", "speed_factor": 0.55, "yield": True, "stop": False,
                                "reason": "slow down, yield"}
    assert parse_answer(text) == ans
    assert parse_answer("Sure!\n```json\n" + text + "\n```") == ans  # wrapped answers parse
    assert set(ANSWER_SCHEMA["required"]) == {"lane", "speed_factor", "yield", "stop", "reason"}
    bad = {
        "no object at all": "not json",
        "is not valid JSON": '{"lane": "route", "speed_factor": }',
        "missing ['stop']": '{"lane": "route", "speed_factor": 0.5, "yield": false, "reason": ""}',
        "unexpected ['speed']": '{"lane": "route", "speed_factor": 0.5, "yield": false, "stop": false, '
                                '"reason": "", "speed": 3}',
        "'lane' must be one of": '{"lane": "ditch", "speed_factor": 0.5, "yield": false, "stop": false, "reason": ""}',
        "'speed_factor' must be a number": '{"lane": "route", "speed_factor": 1.5, "yield": false, "stop": false, '
                                           '"reason": ""}',
        "'yield' must be true or false": '{"lane": "route", "speed_factor": 0.5, "yield": "no", "stop": false, '
                                         '"reason": ""}',
    }
    for needle, text in bad.items():
        with pytest.raises(AnswerError) as err:
            parse_answer(text)
        assert needle.replace("no object at all", "not a JSON object") in str(err.value), (needle, str(err.value))
    with pytest.raises(AnswerError, match="not one of the targets offered"):
        parse_answer(format_answer(ans), ("route", "right"))


def test_answer_of_a_decision_encodes_to_the_deliberative_latent(scene):
    """The answer that describes the deliberative decision, rolled out by the planner's own rollout, gives the
    same planned profile (speed, lateral, stop line) and flags as the deliberative latent."""
    obs, planner, dec = scene
    ans = answer_of_decision(dec)
    assert ans.lane == dec.lane and ans.yields == dec.yields and ans.stop == (dec.v[-1] < 0.3)
    again = planner.rollout(obs, ans.lane, dec.speed_factor, ans.yields, ans.stop)
    z_ref, z = encode_decision(dec, obs), encode_decision(again, obs)
    assert z.shape == (GUIDANCE_DIM,)
    keep = np.r_[0:6, 7:GUIDANCE_DIM]  # all but the value, ranked against fewer candidates
    np.testing.assert_allclose(z[keep], z_ref[keep], atol=1e-6)
    assert 0.0 <= z[6] <= 1.0 + 1e-3


def test_answers_change_the_latent_as_they_say(scene):
    obs, planner, _ = scene
    go = encode_decision(planner.rollout(obs, "route", 1.0, False, False), obs)
    slow = encode_decision(planner.rollout(obs, "route", 0.2, False, False), obs)
    stop = encode_decision(planner.rollout(obs, "route", 1.0, False, True), obs)
    assert go[LANES.index("route")] == 1.0 and slow[4] == pytest.approx(0.2)
    assert slow[9] < go[9]  # a lower speed factor plans slower (at 0.5 s; later both stop for the pedestrians)
    assert stop[24] * 10.0 < 0.3 and stop[8] == 1.0  # stop: the plan ends stopped, with a stop point
    with pytest.raises(ValueError, match="not available at frame"):
        planner.rollout(obs, "left" if "left" not in planner.lane_targets(obs) else "right", 1.0, False, False)


class _Scripted:
    """A chat backend answering from a list (the planner's logic without a model)."""

    description = "scripted"

    def __init__(self, texts):
        self.texts, self.seen = list(texts), []

    def complete(self, msgs, schema=None):
        self.seen.append((msgs, schema))
        return ChatReply(self.texts.pop(0), 0.001)


def test_language_planner_plans_what_the_answer_says_and_raises_outside_the_grammar(scene):
    obs, _, _ = scene
    good = '{"lane": "route", "speed_factor": 0.4, "yield": false, "stop": false, "reason": "slow down"}'
    lp = LanguageSlowPlanner(_Scripted([good, '{"lane": "route"}', "I think we should go left"]))
    dec = lp.plan(obs)
    assert dec.lane == "route" and dec.speed_factor == pytest.approx(0.4) and json.loads(dec.intent)["lane"] == "route"
    targets = lp.rollout.lane_targets(obs)
    assert lp.last.prompt == render_prompt(obs, lp.rollout.lane_summaries(obs))
    assert lp.last.answer.speed_factor == 0.4
    # the backend is asked with the answer schema, its lane restricted to the targets the prompt offers
    schema = lp.backend.seen[0][1]
    assert schema["properties"]["lane"]["enum"] == list(targets) and schema["required"] == ANSWER_SCHEMA["required"]
    with pytest.raises(AnswerError, match="missing"):
        lp.plan(obs)
    with pytest.raises(AnswerError, match="not a JSON object"):
        lp.plan(obs)


def test_slow_planner_spec_is_validated_and_builds_the_planners(tmp_path):
    assert isinstance(make_slow_planner({"kind": "deliberative", "budget": 3}, 2), DeliberativePlanner)
    assert make_slow_planner({}, 4).budget == 4
    with pytest.raises(ValueError, match="unknown option"):
        SlowPlannerSpec.from_dict({"kind": "language", "url": "x"})
    with pytest.raises(ValueError, match="kind must be one of"):
        SlowPlannerSpec.from_dict({"kind": "oracle"})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        make_slow_planner({"kind": "language", "backend": {"kind": "local", "model_dir": str(tmp_path / "no")}}, 2)
    with pytest.raises(ValueError, match="base_url must start with"):
        make_slow_planner({"kind": "language", "backend": {"kind": "openai", "base_url": "localhost:1"}}, 2)


def test_a_driving_lm_of_another_prompt_version_is_refused(tmp_path):
    from asscg.adapters.nuplan_like.llm.planner import check_prompt_version
    from asscg.adapters.nuplan_like.llm.prompt import PROMPT_VERSION

    (tmp_path / "asscg_driving_lm.json").write_text(json.dumps({"prompt_version": PROMPT_VERSION - 1}))
    with pytest.raises(ValueError, match=rf"asscg_driving_lm.json: prompt_version {PROMPT_VERSION - 1}, but the "
                                         rf"prompt is version {PROMPT_VERSION}; distil the driving LM again"):
        check_prompt_version(tmp_path)
    (tmp_path / "asscg_driving_lm.json").write_text(json.dumps({"prompt_version": PROMPT_VERSION}))
    check_prompt_version(tmp_path)
    check_prompt_version(tmp_path / "elsewhere")  # a model that is not a driving LM is not checked


def test_schema_pattern_matches_exactly_the_canonical_answers():
    import re

    from asscg.adapters.nuplan_like.llm.grammar import answer_schema
    from asscg.llm.constrained import UnsupportedSchema, schema_pattern

    pat = re.compile(schema_pattern(answer_schema(("route", "left"))))
    assert pat.fullmatch(format_answer(DrivingAnswer("left", 0.55, True, False, "slow down, yield")))
    assert pat.fullmatch(format_answer(DrivingAnswer("route", 1.0, False, True, "")))
    assert not pat.fullmatch(format_answer(DrivingAnswer("right", 1.0, False, True, "")))  # not offered
    assert not pat.fullmatch('{"lane": "route", "speed_factor": 1.0, "yield": false, "reason": "x"}')
    with pytest.raises(UnsupportedSchema, match="unsupported schema"):
        schema_pattern({"type": "object", "properties": {"a": {"type": "array"}}, "required": ["a"]})
    with pytest.raises(ValueError, match="non-empty subset"):
        answer_schema(("ditch",))


def test_distillation_pairs_of_a_scene_are_written_once_and_match_the_planner(tmp_path):
    """One scene's labelling episode writes its (prompt, answer) pairs atomically, equal to the deliberative
    planner's decisions on the same episode; a second call (a resumed collection) reads the file instead of
    driving again."""
    from asscg.adapters.nuplan_like.llm.distill import PairJob, collect_scene_pairs, drive_and_tap, pair_of
    from asscg.adapters.nuplan_like.manifests import seeds_split

    scene = seeds_split(1, types=("stopping_with_lead",))[0]
    job = PairJob(scene, stride=60, budget=1, driver="idm", path=str(tmp_path / "pairs" / "s.jsonl"))
    assert collect_scene_pairs(job) == job.path
    pairs = [json.loads(line) for line in (tmp_path / "pairs" / "s.jsonl").read_text().splitlines()]
    assert [p["frame"] for p in pairs] == [0, 60, 120]
    for p in pairs:
        line = next(ln for ln in p["prompt"].splitlines() if ln.startswith("targets "))
        targets = tuple(tok.split("=")[0] for tok in line.split()[1:])
        assert parse_answer(p["answer"], targets).lane in targets
        assert p["prompt"].startswith(f"frame {p['frame']} ") and "stopping_with_lead" not in p["prompt"]
    slow = DeliberativePlanner(budget=1)
    assert drive_and_tap(scene, "idm", 60, lambda obs: pair_of(slow, obs)) == pairs
    before = (tmp_path / "pairs" / "s.jsonl").stat().st_mtime_ns
    collect_scene_pairs(job)
    assert (tmp_path / "pairs" / "s.jsonl").stat().st_mtime_ns == before
    assert list((tmp_path / "pairs").iterdir()) == [tmp_path / "pairs" / "s.jsonl"]  # no temporary left behind


def test_lane_lines_name_the_nearest_vehicle_ahead_and_behind_in_each_target_lane():
    """Each target's lead (rear) is a vehicle ahead of (behind) the ego within 2 m of the target's offset, and no
    vehicle the prompt lists clearly inside that lane is nearer."""
    obs = build_observation(run_frames("following_lane_with_lead", 1, "idm", frames=40))
    planner = DeliberativePlanner(budget=0)
    offsets = planner.lane_target_offsets(obs)
    lines = render_prompt(obs, planner.lane_summaries(obs)).splitlines()
    rows = [dict(kv.split("=") for kv in ln.split()[1:]) for ln in lines if ln.split()[0] in ("car", "truck", "cyc")]
    checked = 0
    for name, off in offsets.items():
        tok = next(ln for ln in lines if ln.startswith(f"lane {name} ")).split()
        lead, rear = tok[tok.index("lead") + 1:tok.index("rear")], tok[tok.index("rear") + 1:tok.index("plan")]
        inside = [(int(r["s"]), float(r["v"])) for r in rows if abs(int(r["d"]) - round(off)) <= 1]
        for part, sign in ((lead, 1), (rear, -1)):
            cands = [c for c in inside if sign * c[0] > 0]
            if part == ["none"]:
                assert not cands
                continue
            s = int(part[0].removeprefix("s="))
            assert sign * s > 0 and all(abs(s) <= abs(c[0]) for c in cands)
            checked += 1
    assert checked >= 3  # the scene has vehicles around the ego in the route lane and its neighbours


def test_minority_decisions_are_oversampled_in_an_epoch():
    from asscg.adapters.nuplan_like.llm.distill import DistillConfig, epoch_items

    go = format_answer(DrivingAnswer("route", 1.0, False, False, "go"))
    yields = format_answer(DrivingAnswer("route", 0.5, True, False, "yield"))
    left = format_answer(DrivingAnswer("left", 1.0, False, False, "overtake"))
    pairs = [{"answer": a} for a in (go, go, go, yields, left)]
    assert epoch_items(pairs, 1) == [0, 1, 2, 3, 4]
    assert epoch_items(pairs, 3) == [0, 1, 2, 3, 4, 3, 4, 3, 4]  # the majority answer (route, go) once
    with pytest.raises(ValueError, match="minority_weight must be >= 1"):
        DistillConfig(minority_weight=0)
