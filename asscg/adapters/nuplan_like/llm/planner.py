"""``LanguageSlowPlanner``: a language model as the nuplan_like slow planner.

Per query: the available lane targets (the deliberative planner's own list) with their full-speed plan summaries
under the slow stack's perception (``DeliberativePlanner.lane_summaries``), the prompt (``prompt.messages``),
one chat completion from the backend (with the answer schema, its lane restricted to those targets, for backends
that constrain their output), the parsed answer (``grammar.parse_answer``), and the decision the answer
describes: the deliberative planner's own rollout of that manoeuvre key
(:meth:`~asscg.adapters.nuplan_like.fastslow.slow_planner.DeliberativePlanner.rollout`), so the planned speed and
lateral profile in the 32-d latent (``encode_decision``) are consistent with the answer exactly as they are for a
deliberative decision. The decision's ``intent`` is the canonical answer JSON (logged per frame by the core).

It has the slow planner's interface (``plan(obs) -> SlowDecision``), so ``FastSlowAdapter(slow=...)`` (or the
adapter option ``slow_planner``) takes it unchanged. A backend error or an answer outside the grammar raises: the
core records it for the frame and falls back (Cache within the reuse age, else Drop).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asscg.llm.backends import ChatBackend, make_backend
from asscg.llm.config import BackendConfig

from ..fastslow.slow_planner import DeliberativePlanner, SlowDecision
from ..paths import DRIVING_LM_DIR
from .grammar import ANSWER_SCHEMA, DrivingAnswer, answer_schema, format_answer, parse_answer
from .prompt import PROMPT_VERSION, messages


SLOW_KINDS = ("deliberative", "language")


@dataclass
class LanguageCall:
    """The last query's record: prompt, raw answer, parsed answer, backend time and encode time [s]."""

    prompt: str = ""
    text: str = ""
    answer: DrivingAnswer | None = None
    backend_s: float = 0.0
    rollout_s: float = 0.0


class LanguageSlowPlanner:
    """A chat backend answering in the grammar, encoded through the deliberative planner's rollout.

    Args:
        backend: the chat backend (``asscg.llm.backends``).
        rollout_budget: budget of the deliberative planner whose perception, prediction and rollout encode the
            answer (the rollout of one manoeuvre does not search, so the budget only names the planner).
        noise_per_m: its perception noise (see ``DeliberativePlanner``).
    """

    name = "language"

    def __init__(self, backend: ChatBackend, rollout_budget: int = 0, noise_per_m: float = 0.02):
        self.backend = backend
        self.rollout = DeliberativePlanner(budget=rollout_budget, noise_per_m=noise_per_m)
        self.last = LanguageCall()

    def plan(self, obs) -> SlowDecision:
        lanes = self.rollout.lane_summaries(obs)
        targets = tuple(lanes)
        msgs = messages(obs, lanes)
        call = LanguageCall(prompt=msgs[-1]["content"])
        self.last = call
        reply = self.backend.complete(msgs, answer_schema(targets))
        call.text, call.backend_s = reply.text, reply.wall_s
        answer = parse_answer(reply.text, targets)
        call.answer = answer
        t0 = time.perf_counter()
        dec = self.rollout.rollout(obs, answer.lane, answer.speed_factor, answer.yields, answer.stop)
        call.rollout_s = time.perf_counter() - t0
        dec.intent = format_answer(answer)
        return dec


@dataclass(frozen=True)
class SlowPlannerSpec:
    """The adapter option ``slow_planner`` (``benchmark.adapter_options.slow_planner``).

    Attributes:
        kind: "deliberative" (the search planner) or "language" (a chat backend).
        budget: the deliberative planner's budget (kind "deliberative"; None: the adapter's ``slow_budget``).
        backend: the chat backend (kind "language"): a :class:`~asscg.llm.config.BackendConfig` mapping; the
            default is the built-in driving LM in this process (``kind: local``, ``model_dir`` =
            :data:`DRIVING_LM_DIR`).
    """

    kind: str = "deliberative"
    budget: int | None = None
    backend: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in SLOW_KINDS:
            raise ValueError(f"slow_planner.kind must be one of {SLOW_KINDS}, got {self.kind!r}")
        if self.kind == "deliberative" and self.backend:
            raise ValueError("slow_planner.backend is only read with slow_planner.kind 'language'")

    @classmethod
    def from_dict(cls, options: dict[str, Any]) -> "SlowPlannerSpec":
        unknown = sorted(set(options) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"slow_planner: unknown option(s) {unknown}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**options)

    def backend_config(self) -> BackendConfig:
        opts = dict(self.backend)
        if not opts or (opts.get("kind") == "local" and not opts.get("model_dir")):
            opts = {"kind": "local", "model_dir": str(DRIVING_LM_DIR), **{k: v for k, v in opts.items()
                                                                          if k != "model_dir"}}
        return BackendConfig.from_dict(opts)


def check_prompt_version(model_dir: Path) -> None:
    """Refuse a driving LM distilled on another prompt version (it would read prompts it was not trained on).
    Checkpoints without ``asscg_driving_lm.json`` (any other local model) are not checked."""
    meta_path = model_dir / "asscg_driving_lm.json"
    if not meta_path.is_file():
        return
    found = json.loads(meta_path.read_text()).get("prompt_version")
    if found != PROMPT_VERSION:
        raise ValueError(f"{meta_path}: prompt_version {found}, but the prompt is version {PROMPT_VERSION}; distil "
                         "the driving LM again (python -m asscg.adapters.nuplan_like.llm.distill) or check out the "
                         "prompt it was trained with")


def make_slow_planner(spec: SlowPlannerSpec | dict, default_budget: int) -> DeliberativePlanner | LanguageSlowPlanner:
    """The slow planner ``spec`` describes (a backend of kind "openai" checks its server now, so an unreachable
    one fails here, naming the URL, before any episode starts)."""
    spec = SlowPlannerSpec.from_dict(spec) if isinstance(spec, dict) else spec
    if spec.kind == "deliberative":
        return DeliberativePlanner(budget=default_budget if spec.budget is None else spec.budget)
    cfg = spec.backend_config()
    if cfg.kind == "local":
        if not Path(cfg.model_dir).is_dir():
            raise FileNotFoundError(f"slow_planner.backend.model_dir {cfg.model_dir} does not exist (the built-in "
                                    "driving LM is made by `python -m asscg.adapters.nuplan_like.llm.distill`)")
        check_prompt_version(Path(cfg.model_dir))
    return LanguageSlowPlanner(make_backend(cfg, ANSWER_SCHEMA))
