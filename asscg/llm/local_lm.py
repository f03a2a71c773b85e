"""A causal-LM checkpoint directory, loaded offline with ``transformers`` and run greedily (or sampled) on chat
messages. Shared by the in-process backend and by ``asscg serve-slow``.

A checkpoint directory is what ``save_pretrained`` writes: ``config.json``, ``model.safetensors`` (weights only:
``use_safetensors=True``, nothing is unpickled) and the tokenizer files. Messages become the model's input through
the tokenizer's chat template when it has one, else through :data:`PLAIN_TEMPLATE`.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

PLAIN_TEMPLATE = ("{% for m in messages %}<|{{ m['role'] }}|>\n{{ m['content'] }}\n{% endfor %}"
                  "{% if add_generation_prompt %}<|assistant|>\n{% endif %}")
"""The chat template used for a tokenizer without one."""


def offline() -> None:
    """Forbid every Hugging Face Hub download in this process (set before ``transformers`` is imported)."""
    os.environ["HF_HUB_OFFLINE"] = "1"
    os.environ["TRANSFORMERS_OFFLINE"] = "1"


@dataclass(frozen=True)
class Generation:
    """One answer: its text, prompt and generated token counts and the compute time [s]."""

    text: str
    prompt_tokens: int
    completion_tokens: int
    compute_s: float
    finish_reason: str


class LocalCausalLM:
    """A checkpoint directory ready to answer chat messages.

    Args:
        model_dir: the directory (``config.json``, ``*.safetensors``, tokenizer files).
        threads: torch threads used while generating (None: leave torch's setting).

    Raises:
        FileNotFoundError: the directory or its ``config.json`` is missing (the message names the path).
    """

    def __init__(self, model_dir: str | os.PathLike, threads: int | None = None):
        offline()
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        path = Path(model_dir)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(f"no causal-LM checkpoint at {path} (expected {path / 'config.json'}, the "
                                    "weights as *.safetensors and the tokenizer files)")
        if threads is not None:
            torch.set_num_threads(int(threads))
        self.path = path
        self.tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
        self.model = AutoModelForCausalLM.from_pretrained(str(path), local_files_only=True, use_safetensors=True)
        self.model.eval()
        self.name = path.name
        self._lock = threading.Lock()  # one generation at a time: the model is not re-entrant on CPU

    def __deepcopy__(self, memo: dict) -> "LocalCausalLM":
        # The loaded checkpoint does not change at inference: deep copies of the worlds and adapters that hold it
        # (e.g. a scene's lockstep behaviour rollouts) share it, and its lock, since the model is not re-entrant.
        memo[id(self)] = self
        return self

    def render(self, messages: list[dict]) -> str:
        """The model's input text for ``messages`` (its chat template, else :data:`PLAIN_TEMPLATE`)."""
        template = self.tokenizer.chat_template or PLAIN_TEMPLATE
        return self.tokenizer.apply_chat_template(messages, chat_template=template, tokenize=False,
                                                  add_generation_prompt=True)

    def generate(self, messages: list[dict], max_tokens: int = 64, temperature: float = 0.0,
                 seed: int = 0, schema: dict | None = None) -> Generation:
        """Answer ``messages`` (a list of ``{"role", "content"}``); greedy at ``temperature`` 0. With ``schema``
        (a flat object JSON schema, see :mod:`asscg.llm.constrained`) only tokens that keep the answer a prefix of
        a valid object may be generated.

        Raises:
            UnsupportedSchema: ``schema`` is not one constrained decoding supports.
        """
        import torch

        from .constrained import PrefixConstraint, schema_pattern

        pattern = None if schema is None else schema_pattern(schema)

        for i, m in enumerate(messages):
            if not isinstance(m, dict) or not isinstance(m.get("role"), str) or not isinstance(m.get("content"), str):
                raise ValueError(f"messages[{i}] must be an object with string 'role' and 'content'")
        text = self.render(messages)
        with self._lock, torch.no_grad():
            t0 = time.perf_counter()
            ids = self.tokenizer(text, return_tensors="pt", add_special_tokens=False)
            cfg = self.model.config.to_dict()
            limit = cfg.get("max_position_embeddings") or cfg.get("n_positions")  # context length [tokens]
            n_prompt = int(ids["input_ids"].shape[1])
            if limit and n_prompt + max_tokens > limit:
                max_tokens = max(limit - n_prompt, 0)
                if max_tokens == 0:
                    raise ValueError(f"{self.path}: the prompt has {n_prompt} tokens, the model's context is {limit}")
            kwargs = {"do_sample": temperature > 0}
            if temperature > 0:
                torch.manual_seed(seed)
                kwargs["temperature"] = float(temperature)
            pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else \
                self.tokenizer.eos_token_id
            if pattern is not None:
                kwargs["prefix_allowed_tokens_fn"] = PrefixConstraint(self.tokenizer, pattern, n_prompt)
            out = self.model.generate(**ids, max_new_tokens=int(max_tokens), pad_token_id=pad,
                                      eos_token_id=self.tokenizer.eos_token_id, **kwargs)
            new = out[0, n_prompt:]
            eos = self.tokenizer.eos_token_id
            finished = eos is not None and len(new) > 0 and int(new[-1]) == eos
            answer = self.tokenizer.decode(new, skip_special_tokens=True)
            dt = time.perf_counter() - t0
        return Generation(answer, n_prompt, int(len(new)), dt, "stop" if finished else "length")
