"""The served path of the language-model slow planner, against real processes on loopback: ``asscg serve-slow``
with the committed driving LM, a server that stalls, a port nobody listens on, and a server killed in the middle
of an episode. Every test here has ``serve`` in its name."""

import time

import pytest
from _helpers import run_frames
from _served import free_port, start_server, start_stalling_server, stop

pytest.importorskip("openai")
pytest.importorskip("transformers")
pytest.importorskip("fastapi")

from asscg.adapters.nuplan_like.benchmark import ExpertRecord, NuplanLikeBenchmark  # noqa: E402
from asscg.adapters.nuplan_like.fastslow.adapter import FastSlowAdapter  # noqa: E402
from asscg.adapters.nuplan_like.fastslow.slow_planner import DeliberativePlanner  # noqa: E402
from asscg.adapters.nuplan_like.llm.grammar import parse_answer  # noqa: E402
from asscg.adapters.nuplan_like.llm.planner import DRIVING_LM_DIR, LanguageSlowPlanner  # noqa: E402
from asscg.adapters.nuplan_like.llm.prompt import messages  # noqa: E402
from asscg.adapters.nuplan_like.world.observation import build_observation  # noqa: E402
from asscg.core.pipeline import slow_fallbacks  # noqa: E402
from asscg.core.policies import make_policy  # noqa: E402
from asscg.core.protocols import Scenario  # noqa: E402
from asscg.core.runner import run_episode  # noqa: E402
from asscg.core.runtime import RuntimeConfig  # noqa: E402
from asscg.llm.backends import BackendError, BackendUnavailable, OpenAIChatBackend  # noqa: E402
from asscg.llm.config import BackendConfig  # noqa: E402

SCENE = Scenario("following_lane_with_lead/2", "following_lane_with_lead", 2)


def _cheap_record(stype, seed):
    return ExpertRecord(stype, seed, 0, 0, False, None)


def _bench(n_frames: int) -> NuplanLikeBenchmark:
    bench = NuplanLikeBenchmark(use_cache=False)
    bench.n_frames = n_frames  # a prefix of the episode: every frame runs, the score says "incomplete"
    bench._compute_expert = _cheap_record  # the expert's rollout only scores; these tests read the frames
    return bench


def _backend(port: int, **kw) -> OpenAIChatBackend:
    return OpenAIChatBackend(BackendConfig(base_url=f"http://127.0.0.1:{port}/v1", model="driving_lm", **kw))


@pytest.fixture(scope="module")
def lm_dir():
    assert (DRIVING_LM_DIR / "config.json").is_file(), f"the driving LM is not at {DRIVING_LM_DIR}"
    return DRIVING_LM_DIR


@pytest.fixture(scope="module")
def server(lm_dir):
    port = free_port()
    proc = start_server(lm_dir, port)
    yield port
    stop(proc)


def test_serve_slow_answers_openai_clients_and_drives_an_episode(server):
    port = server
    backend = _backend(port)
    assert backend.check() == ["driving_lm"]
    obs = build_observation(run_frames(SCENE.scenario_type, SCENE.seed, "idm", frames=2))
    planner = DeliberativePlanner(budget=0)
    targets = planner.lane_targets(obs)
    lanes = planner.lane_summaries(obs)
    reply = backend.complete(messages(obs, lanes))
    assert parse_answer(reply.text, targets).lane in targets and reply.wall_s > 0
    # the server's own record of the call: token counts and the model's compute time
    import httpx

    raw = httpx.post(f"http://127.0.0.1:{port}/v1/chat/completions",
                     json={"messages": messages(obs, {"route": lanes["route"]}), "max_tokens": 48}, timeout=30).json()
    assert raw["usage"]["completion_tokens"] > 0 and raw["usage"]["compute_s"] > 0
    other = {"model": "other", "messages": messages(obs, {"route": lanes["route"]})}
    assert httpx.post(f"http://127.0.0.1:{port}/v1/chat/completions", json=other, timeout=30).status_code == 404
    # an episode prefix with the served planner: every query answers, lands, and is logged as the frame's intent
    ad = FastSlowAdapter(weights=None, slow=LanguageSlowPlanner(backend))
    ep = run_episode(_bench(8), ad, make_policy("every_4"), SCENE)
    queried = [f for f in ep.frames if f.used == "fresh"]
    assert [f.frame for f in queried] == [0, 4] and not any(f.slow_error for f in ep.frames)
    assert all(parse_answer(f.intent) for f in queried) and all(f.slow_compute_s > 0 for f in queried)
    assert [f.used for f in ep.frames[1:4]] == ["cache"] * 3
    # asynchronous runtime: the loop goes on while the request is in flight across the process boundary; the
    # frames record what the loop waited (frame_s) and the landed calls what the slow planner spent per call
    ep = run_episode(_bench(40), ad, make_policy("always"), SCENE, runtime=RuntimeConfig(mode="async"))
    spent = [f.slow_compute_s for f in ep.frames if f.slow_compute_s > 0]
    waited = sorted(f.frame_s for f in ep.frames)
    assert spent and not any(f.slow_error for f in ep.frames)
    assert any(f.slow_pending for f in ep.frames)  # frames went on while a call was in flight
    assert waited[len(waited) // 2] < min(spent)  # the typical frame waited far less than one call took


def test_serve_slow_truncated_answer_is_a_recorded_fallback(server):
    """A malformed answer (here: cut off by max_tokens, as a server does) is the frame's slow error; the frame
    falls back to the buffer (Cache) or, with nothing in it, Drop."""
    backend = _backend(server, max_tokens=6)
    ad = FastSlowAdapter(weights=None, slow=LanguageSlowPlanner(backend))
    ep = run_episode(_bench(4), ad, make_policy("always"), SCENE)
    assert len(ep.frames) == 4
    assert all(f.slow_error.startswith("AnswerError") for f in ep.frames)
    assert all(f.used == "drop" for f in ep.frames)
    assert slow_fallbacks([ep])["slow_fallback_reasons"] == {"AnswerError": 4}


def test_serve_slow_unreachable_at_start_names_the_url_before_any_episode():
    port = free_port()  # nobody listens there
    url = f"http://127.0.0.1:{port}/v1"
    t0 = time.perf_counter()
    with pytest.raises(BackendUnavailable, match=f"{url} is unreachable"):
        FastSlowAdapter(weights=None, slow_planner={"kind": "language", "backend": {
            "kind": "openai", "base_url": url, "timeout_s": 2.0}})
    assert time.perf_counter() - t0 < 10


def test_serve_slow_timeout_falls_back_and_the_loop_goes_on():
    port = free_port()
    proc = start_stalling_server(port)
    try:
        backend = _backend(port, timeout_s=0.5, check_at_start=False)
        t0 = time.perf_counter()
        with pytest.raises(BackendError, match="no answer within 0.5 s"):
            backend.complete([{"role": "user", "content": "hi"}])
        assert time.perf_counter() - t0 < 3.0
        ad = FastSlowAdapter(weights=None, slow=LanguageSlowPlanner(backend))
        ep = run_episode(_bench(3), ad, make_policy("always"), SCENE)
        assert len(ep.frames) == 3 and all("timeout" in f.slow_error for f in ep.frames)
        assert all(f.used == "drop" for f in ep.frames)
    finally:
        stop(proc)


class _KillAt:
    """every_K that kills the server process just before frame ``at`` is decided."""

    def __init__(self, k, at, proc):
        self.base, self.at, self.proc = make_policy(f"every_{k}"), at, proc
        self.name, self.learned, self.privileged = self.base.name, False, False

    def reset(self, context):
        self.base.reset(context)

    def act(self, inp):
        if inp.frame == self.at:
            stop(self.proc)
        return self.base.act(inp)


def test_serve_slow_killed_mid_episode_completes_with_cache_then_drop(lm_dir):
    """The server dies at frame 6 of a 12-frame run that queries every 3 frames with a reuse age of 5: the
    queries of frames 6 and 9 fail (connection refused); frame 6 reuses the guidance of frame 3 (age 3 <= 5), from
    frame 9 on the buffer is too old, so Drop (the Caches of frames 10 and 11 are forced Queries that fail too);
    every frame runs and each fallback is recorded and counted."""
    port = free_port()
    proc = start_server(lm_dir, port)
    try:
        ad = FastSlowAdapter(weights=None, slow=LanguageSlowPlanner(_backend(port, timeout_s=5.0)))
        ep = run_episode(_bench(12), ad, _KillAt(3, 6, proc), SCENE, runtime=RuntimeConfig(max_reuse_age=5))
    finally:
        stop(proc)
    used = [f.used for f in ep.frames]
    assert len(ep.frames) == 12
    assert used[:6] == ["fresh", "cache", "cache", "fresh", "cache", "cache"]
    assert used[6:9] == ["cache"] * 3  # ages 3, 4, 5 reuse frame 3's guidance (the failed query of 6 included)
    assert used[9:] == ["drop"] * 3  # from age 6 > 5 on: the failed query of frame 9 and the Caches after it
    # an expired Cache is a forced Query (the buffer's max_reuse_age rule): frames 10 and 11 ask again, and fail
    assert [f.forced for f in ep.frames[10:]] == ["max_reuse_age"] * 2
    errors = {f.frame: f.slow_error for f in ep.frames if f.slow_error}
    assert sorted(errors) == [6, 9, 10, 11] and all(e.startswith("BackendError") for e in errors.values())
    assert slow_fallbacks([ep]) == {"slow_fallbacks": 4, "slow_fallbacks_per_scene": 4.0,
                                    "slow_fallback_reasons": {"BackendError": 4}}
