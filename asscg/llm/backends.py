"""Chat backends behind one small protocol: ``complete(messages) -> ChatReply``.

* :class:`OpenAIChatBackend`: any OpenAI-compatible ``/v1/chat/completions`` server through the official
  ``openai`` client (base URL, model, API key from an environment variable, timeout, retries, and a JSON-schema
  ``response_format`` where the server supports it).
* :class:`LocalChatBackend`: a causal-LM checkpoint directory in this process (:class:`~asscg.llm.local_lm.LocalCausalLM`).

Errors are raised, never swallowed: a slow planner built on a backend lets them reach the core, which records
them per frame and falls back (Cache within the reuse age, else Drop).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Protocol

from .config import BackendConfig


class BackendUnavailable(RuntimeError):
    """The backend cannot be reached or loaded (the message names the URL or the directory)."""


class BackendError(RuntimeError):
    """A request failed: timeout, connection lost, HTTP error, empty answer (the message names the URL)."""


@dataclass(frozen=True)
class ChatReply:
    """What a backend answered: the text, and the time the request took end to end [s]."""

    text: str
    wall_s: float


class ChatBackend(Protocol):
    """A chat-completions backend."""

    description: str

    def complete(self, messages: list[dict], schema: dict | None = None) -> ChatReply:
        """The answer to ``messages``, constrained by the JSON ``schema`` where the backend can (None: the
        backend's own default); raises :class:`BackendError` on failure."""


class OpenAIChatBackend:
    """An OpenAI-compatible server (see the module docstring).

    Args:
        config: ``kind="openai"``.
        schema: the JSON schema of a valid answer (sent as ``response_format`` unless ``config.json_schema`` is
            "off"); ``None``: free text.

    Raises:
        BackendUnavailable: with ``config.check_at_start``, the server did not answer ``GET {base_url}/models``.
    """

    def __init__(self, config: BackendConfig, schema: dict | None = None):
        if config.kind != "openai":
            raise ValueError(f"OpenAIChatBackend needs kind 'openai', got {config.kind!r}")
        import openai

        self._openai = openai
        self.config = config
        self.url = config.base_url.rstrip("/")
        self.description = f"openai-compatible server {self.url} (model {config.model!r})"
        key = os.environ.get(config.api_key_env) or "EMPTY"
        self.client = openai.OpenAI(base_url=self.url, api_key=key, timeout=config.timeout_s,
                                    max_retries=config.retries)
        self.schema = schema
        self._use_schema = config.json_schema != "off"
        if config.check_at_start:
            self.check()

    def __deepcopy__(self, memo: dict) -> "OpenAIChatBackend":
        # The client (its connection pool) is thread-safe and what it learnt of the server holds for every copy:
        # deep copies of the adapters that hold it (a scene's lockstep rollouts) share it.
        memo[id(self)] = self
        return self

    def check(self) -> list[str]:
        """The server's model ids (``GET /models``); raises :class:`BackendUnavailable` naming the URL."""
        try:
            return [m.id for m in self.client.models.list().data]
        except self._openai.APIError as exc:
            raise BackendUnavailable(f"slow planner server {self.url} is unreachable or refused GET /models "
                                     f"({type(exc).__name__}: {exc}); start it (e.g. `asscg serve-slow --port "
                                     f"...`) or fix benchmark.adapter_options.slow_planner.backend.base_url") from exc

    def complete(self, messages: list[dict], schema: dict | None = None) -> ChatReply:
        cfg = self.config
        t0 = time.perf_counter()
        kwargs = {}
        schema = self.schema if schema is None else schema
        if schema is not None and self._use_schema:
            kwargs["response_format"] = {"type": "json_schema",
                                         "json_schema": {"name": "answer", "schema": schema, "strict": True}}
        try:
            resp = self.client.chat.completions.create(model=cfg.model, messages=messages, max_tokens=cfg.max_tokens,
                                                       temperature=cfg.temperature, **kwargs)
        except (self._openai.BadRequestError, self._openai.UnprocessableEntityError) as exc:  # HTTP 400 / 422
            if not (self._use_schema and cfg.json_schema == "auto"):
                raise BackendError(f"{self.url}: request refused: {exc}") from exc
            self._use_schema = False  # the server does not take response_format: ask without it from now on
            return self.complete(messages, schema)
        except self._openai.APITimeoutError as exc:
            raise BackendError(f"{self.url}: no answer within {cfg.timeout_s} s (timeout)") from exc
        except self._openai.APIError as exc:
            raise BackendError(f"{self.url}: request failed ({type(exc).__name__}: {exc})") from exc
        if not resp.choices or resp.choices[0].message.content is None:
            raise BackendError(f"{self.url}: the answer has no message content")
        return ChatReply(resp.choices[0].message.content, time.perf_counter() - t0)


class LocalChatBackend:
    """A checkpoint directory answered in this process (``kind="local"``; offline, greedy at temperature 0), with
    JSON-schema-constrained decoding (:mod:`asscg.llm.constrained`) unless ``config.json_schema`` is "off".

    Raises:
        BackendUnavailable: the directory is not a loadable checkpoint (the message names it).
    """

    def __init__(self, config: BackendConfig, schema: dict | None = None, threads: int | None = None):
        if config.kind != "local":
            raise ValueError(f"LocalChatBackend needs kind 'local', got {config.kind!r}")
        from .local_lm import LocalCausalLM

        self.config = config
        try:
            self.lm = LocalCausalLM(config.model_dir, threads=threads)
        except (OSError, ValueError) as exc:
            raise BackendUnavailable(f"slow planner checkpoint {config.model_dir} cannot be loaded: {exc}") from exc
        self.description = f"local checkpoint {config.model_dir}"
        self.schema = schema

    def complete(self, messages: list[dict], schema: dict | None = None) -> ChatReply:
        t0 = time.perf_counter()
        schema = self.schema if schema is None else schema
        gen = self.lm.generate(messages, self.config.max_tokens, self.config.temperature,
                               schema=None if self.config.json_schema == "off" else schema)
        return ChatReply(gen.text, time.perf_counter() - t0)


def make_backend(config: BackendConfig, schema: dict | None = None) -> ChatBackend:
    """The backend ``config.kind`` names."""
    if config.kind == "openai":
        return OpenAIChatBackend(config, schema)
    return LocalChatBackend(config, schema)
