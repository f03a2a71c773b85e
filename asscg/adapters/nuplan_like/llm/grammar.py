"""The answer grammar: one JSON object with exactly the keys of :data:`ANSWER_SCHEMA`.

``{"lane": "route", "speed_factor": 0.85, "yield": false, "stop": false, "reason": "keep speed"}``

* ``lane``: a lane target, one of :data:`~asscg.adapters.nuplan_like.fastslow.slow_planner.LANES` and, when the
  prompt lists them, one of the targets available at the frame;
* ``speed_factor``: the IDM speed factor of the manoeuvre (fraction of the speed limit aimed for), in
  [:data:`MIN_FACTOR`, 1];
* ``yield``: yield to crossing traffic; ``stop``: the plan comes to a stop within 8 s (< 0.3 m/s);
* ``reason``: a short text (at most :data:`MAX_REASON` characters).

:func:`parse_answer` accepts the object alone or wrapped in text or a Markdown code fence (servers without
constrained decoding often add one) and raises :class:`AnswerError` naming what is wrong. :func:`format_answer`
writes the canonical compact form the driving LM is trained on.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from ..fastslow.slow_planner import LANES, SlowDecision

MIN_FACTOR = 0.05
MAX_REASON = 80
KEYS = ("lane", "speed_factor", "yield", "stop", "reason")

ANSWER_SCHEMA = {
    "type": "object",
    "properties": {
        "lane": {"type": "string", "enum": list(LANES)},
        "speed_factor": {"type": "number", "minimum": MIN_FACTOR, "maximum": 1.0},
        "yield": {"type": "boolean"},
        "stop": {"type": "boolean"},
        "reason": {"type": "string", "maxLength": MAX_REASON},
    },
    "required": list(KEYS),
    "additionalProperties": False,
}
"""JSON schema of an answer (sent as ``response_format`` to servers that constrain output with it)."""


def answer_schema(targets: tuple[str, ...] | None = None) -> dict:
    """:data:`ANSWER_SCHEMA` with the lane restricted to ``targets`` (the ones a prompt offers; None: all)."""
    if targets is None:
        return ANSWER_SCHEMA
    bad = [t for t in targets if t not in LANES]
    if bad or not targets:
        raise ValueError(f"answer_schema: targets must be a non-empty subset of {LANES}, got {tuple(targets)}")
    props = {**ANSWER_SCHEMA["properties"], "lane": {"type": "string", "enum": list(targets)}}
    return {**ANSWER_SCHEMA, "properties": props}


class AnswerError(ValueError):
    """An answer that is not valid JSON or is outside the grammar (the message names the field and the text)."""


@dataclass(frozen=True)
class DrivingAnswer:
    """A parsed answer (see the module docstring); ``yields`` is the JSON key ``yield``."""

    lane: str
    speed_factor: float
    yields: bool
    stop: bool
    reason: str = ""

    @property
    def decision(self) -> tuple[str, bool, bool]:
        """The decision key the agreement figures compare: (lane target, yield, stop)."""
        return self.lane, self.yields, self.stop

    def __post_init__(self):
        if self.lane not in LANES:
            raise AnswerError(f"answer field 'lane' must be one of {LANES}, got {self.lane!r}")
        f = self.speed_factor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not MIN_FACTOR <= float(f) <= 1.0:
            raise AnswerError(f"answer field 'speed_factor' must be a number in [{MIN_FACTOR}, 1], got {f!r}")
        for name in ("yields", "stop"):
            if not isinstance(getattr(self, name), bool):
                key = "yield" if name == "yields" else name
                raise AnswerError(f"answer field {key!r} must be true or false, got {getattr(self, name)!r}")
        if not isinstance(self.reason, str) or len(self.reason) > MAX_REASON:
            raise AnswerError(f"answer field 'reason' must be a string of at most {MAX_REASON} characters")

    def to_dict(self) -> dict:
        return {"lane": self.lane, "speed_factor": round(float(self.speed_factor), 2), "yield": self.yields,
                "stop": self.stop, "reason": self.reason}


def format_answer(answer: DrivingAnswer) -> str:
    """The canonical compact JSON of ``answer`` (keys in :data:`KEYS` order, speed factor to 0.01)."""
    return json.dumps(answer.to_dict(), separators=(", ", ": "))


def _json_object(text: str) -> str:
    start = text.find("{")
    end = text.rfind("}")
    if start < 0 or end < start:
        raise AnswerError(f"answer is not a JSON object: {text[:120]!r}")
    return text[start:end + 1]


def parse_answer(text: str, targets: tuple[str, ...] | None = None) -> DrivingAnswer:
    """Parse a model's answer; ``targets``: the lane targets the prompt offered (None: any of LANES).

    Raises:
        AnswerError: not JSON, a missing or extra key, a value outside the grammar, a lane not offered.
    """
    if not isinstance(text, str):
        raise AnswerError(f"answer must be text, got {type(text).__name__}")
    try:
        obj = json.loads(_json_object(text))
    except json.JSONDecodeError as exc:
        raise AnswerError(f"answer is not valid JSON ({exc.msg} at column {exc.colno}): {text[:120]!r}") from None
    if not isinstance(obj, dict):
        raise AnswerError(f"answer must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in KEYS if k not in obj]
    extra = sorted(set(obj) - set(KEYS))
    if missing or extra:
        raise AnswerError(f"answer keys must be {list(KEYS)}: missing {missing}, unexpected {extra}: {text[:120]!r}")
    ans = DrivingAnswer(obj["lane"], obj["speed_factor"], obj["yield"], obj["stop"], obj["reason"])
    if targets is not None and ans.lane not in targets:
        raise AnswerError(f"answer field 'lane' is {ans.lane!r}, not one of the targets offered at this frame "
                          f"{tuple(targets)}")
    return ans


def reason_of(dec: SlowDecision) -> str:
    """A short reason for a decision (what the driving LM learns to write): speed change, yield, stop line."""
    v0, v_end = float(dec.v[0]), float(dec.v[-1])
    parts = ["stop" if v_end < 0.3 else "keep speed" if abs(v_end - v0) < 1.0 else
             ("speed up" if v_end > v0 else "slow down")]
    if dec.yields:
        parts.append("yield")
    if dec.stop_s is not None:
        parts.append(f"stop line {int(round(dec.stop_s))} m")
    return ", ".join(parts)


def answer_of_decision(dec: SlowDecision) -> DrivingAnswer:
    """The answer that describes a deliberative decision (the distillation target; ``stop`` = its plan ends
    below 0.3 m/s)."""
    return DrivingAnswer(dec.lane, round(min(max(float(dec.speed_factor), MIN_FACTOR), 1.0), 2), bool(dec.yields),
                         bool(float(dec.v[-1]) < 0.3), reason_of(dec))
