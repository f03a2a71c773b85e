"""``BackendConfig``: which chat backend a language-model slow planner talks to (a frozen, validated value)."""

from __future__ import annotations

from dataclasses import dataclass

BACKEND_KINDS = ("openai", "local")
JSON_SCHEMA_MODES = ("auto", "on", "off")


@dataclass(frozen=True)
class BackendConfig:
    """A chat backend.

    Attributes:
        kind: "openai" (any OpenAI-compatible chat-completions server: vLLM, llama.cpp server, Ollama, SGLang,
            ``asscg serve-slow``) or "local" (a causal-LM checkpoint directory loaded in this process with
            ``transformers``, offline).
        base_url: the server's API root, e.g. ``http://127.0.0.1:8000/v1`` (kind "openai").
        model: the model name sent to the server (kind "openai"); for "local" only a label.
        api_key_env: name of the environment variable holding the API key (kind "openai"); unset or empty
            variable: the key "EMPTY" (local servers ignore it).
        timeout_s: per-request timeout [s] (kind "openai").
        retries: retries of a failed request by the client (kind "openai"; connection errors, 5xx, 429).
        max_tokens: most tokens generated per answer.
        temperature: sampling temperature; 0 = greedy (deterministic answers).
        json_schema: constrain the output with a JSON-schema ``response_format``: "on" always, "off" never,
            "auto" tries it and, when the server refuses it (HTTP 400/422), asks without it from then on.
        model_dir: the checkpoint directory (kind "local"): ``config.json`` + ``*.safetensors`` + tokenizer files.
        check_at_start: kind "openai": ask the server for its models when the backend is built, so an
            unreachable server is a clear error naming the URL before any episode starts.
    """

    kind: str = "openai"
    base_url: str = "http://127.0.0.1:8000/v1"
    model: str = "driving-lm"
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 10.0
    retries: int = 0
    max_tokens: int = 64
    temperature: float = 0.0
    json_schema: str = "auto"
    model_dir: str | None = None
    check_at_start: bool = True

    def __post_init__(self):
        if self.kind not in BACKEND_KINDS:
            raise ValueError(f"slow backend: kind must be one of {BACKEND_KINDS}, got {self.kind!r}")
        if self.kind == "openai" and not self.base_url.startswith(("http://", "https://")):
            raise ValueError(f"slow backend: base_url must start with http:// or https://, got {self.base_url!r}")
        if self.kind == "local" and not self.model_dir:
            raise ValueError("slow backend: kind 'local' needs model_dir (a checkpoint directory)")
        if not self.timeout_s > 0:
            raise ValueError(f"slow backend: timeout_s must be > 0 [s], got {self.timeout_s!r}")
        if self.retries < 0:
            raise ValueError(f"slow backend: retries must be >= 0, got {self.retries!r}")
        if self.max_tokens < 1:
            raise ValueError(f"slow backend: max_tokens must be >= 1, got {self.max_tokens!r}")
        if self.temperature < 0:
            raise ValueError(f"slow backend: temperature must be >= 0, got {self.temperature!r}")
        if self.json_schema not in JSON_SCHEMA_MODES:
            raise ValueError(f"slow backend: json_schema must be one of {JSON_SCHEMA_MODES}, got {self.json_schema!r}")

    @classmethod
    def from_dict(cls, options: dict) -> "BackendConfig":
        """From a config mapping; unknown keys are an error naming them."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"slow backend: unknown option(s) {unknown}; known: {sorted(known)}")
        return cls(**options)
