"""``asscg serve-slow``: an OpenAI-compatible chat-completions endpoint for a local causal-LM checkpoint.

Routes: ``GET /v1/models``, ``POST /v1/chat/completions`` (``messages``, ``max_tokens``, ``temperature``,
``seed``, ``response_format``: ``{"type": "json_schema", "json_schema": {"schema": ...}}`` constrains the answer
to the schema (:mod:`asscg.llm.constrained`; an unsupported schema is HTTP 400), other types are accepted and not
enforced), ``GET /health``. One generation runs at a time (CPU). Each answer reports its compute time in
``usage.compute_s`` [s] beside the token counts.
"""

# No ``from __future__ import annotations`` here: FastAPI reads the request model from the route's annotation, and
# the models are defined inside make_app (pydantic is imported only when serving).
import time
import uuid
from pathlib import Path


def make_app(lm, model_name: str | None = None):
    """The FastAPI application serving ``lm`` (a :class:`~asscg.llm.local_lm.LocalCausalLM`)."""
    from fastapi import FastAPI, HTTPException
    from pydantic import BaseModel, Field

    name = model_name or lm.name

    class Message(BaseModel):
        role: str
        content: str

    class ChatRequest(BaseModel):
        model: str | None = None
        messages: list[Message] = Field(min_length=1)
        max_tokens: int | None = Field(default=None, ge=1, le=4096)
        max_completion_tokens: int | None = Field(default=None, ge=1, le=4096)
        temperature: float = Field(default=0.0, ge=0.0)
        seed: int = 0
        response_format: dict | None = None

    app = FastAPI(title="asscg slow planner", version="1")

    @app.get("/health")
    def health() -> dict:
        return {"status": "ok", "model": name}

    @app.get("/v1/models")
    def models() -> dict:
        return {"object": "list", "data": [{"id": name, "object": "model", "created": 0, "owned_by": "asscg"}]}

    @app.post("/v1/chat/completions")
    def chat(req: ChatRequest) -> dict:  # a plain def: FastAPI runs it on a worker thread
        if req.model not in (None, name):
            raise HTTPException(404, f"model {req.model!r} is not served here (this server serves {name!r})")
        limit = req.max_completion_tokens or req.max_tokens or 64
        fmt = req.response_format or {}
        schema = (fmt.get("json_schema") or {}).get("schema") if fmt.get("type") == "json_schema" else None
        try:
            gen = lm.generate([m.model_dump() for m in req.messages], limit, req.temperature, req.seed, schema=schema)
        except ValueError as exc:  # an unsupported schema included: the client may ask without it
            raise HTTPException(400, str(exc)) from exc
        return {"id": f"chatcmpl-{uuid.uuid4().hex[:16]}", "object": "chat.completion", "created": int(time.time()),
                "model": name,
                "choices": [{"index": 0, "message": {"role": "assistant", "content": gen.text},
                             "finish_reason": gen.finish_reason}],
                "usage": {"prompt_tokens": gen.prompt_tokens, "completion_tokens": gen.completion_tokens,
                          "total_tokens": gen.prompt_tokens + gen.completion_tokens,
                          "compute_s": round(gen.compute_s, 6)}}

    return app


def serve(model_dir: str | Path, host: str = "127.0.0.1", port: int = 8000, threads: int = 1,
          model_name: str | None = None) -> None:
    """Load the checkpoint in ``model_dir`` and serve it until interrupted; ``model_name``: the id clients name
    (default: the folder's name). ``asscg serve-slow`` without ``--model`` passes a suite's built-in slow model
    (``SuiteFactory.slow_model``)."""
    import uvicorn

    from .local_lm import LocalCausalLM

    lm = LocalCausalLM(Path(model_dir), threads=threads)
    uvicorn.run(make_app(lm, model_name), host=host, port=int(port), log_level="warning")
