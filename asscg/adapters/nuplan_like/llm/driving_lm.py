"""The built-in driving LM: a small standard ``transformers`` decoder (GPT-2 architecture) with a byte-level BPE
tokenizer trained here with ``tokenizers``, saved as an ordinary checkpoint directory (``config.json``,
``model.safetensors``, ``tokenizer.json`` + ``tokenizer_config.json`` with its chat template), so the local backend,
``asscg serve-slow`` and any OpenAI-compatible server that runs GPT-2 checkpoints (vLLM, ...) load it.

Its chat template keeps the user and assistant turns and leaves the system turn out: the model was distilled on
(scene prompt, answer) pairs (``distill``), and the system prompt, the same for every query, carries no
information for it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable

BOS, EOS, PAD = "<|bos|>", "<|eos|>", "<|pad|>"
USER, ASSISTANT = "<|user|>", "<|assistant|>"
SPECIAL = (PAD, BOS, EOS, USER, ASSISTANT)
CHAT_TEMPLATE = ("{{ '" + BOS + "' }}{% for m in messages %}{% if m['role'] == 'user' %}{{ '" + USER + "' }}"
                 "{{ m['content'] }}{% elif m['role'] == 'assistant' %}{{ '" + ASSISTANT + "' }}{{ m['content'] }}"
                 "{{ '" + EOS + "' }}{% endif %}{% endfor %}{% if add_generation_prompt %}{{ '" + ASSISTANT + "' }}"
                 "{% endif %}")
"""The driving LM's chat template (system turns are left out, see the module docstring)."""


@dataclass(frozen=True)
class DrivingLMConfig:
    """Size of the driving LM.

    Attributes:
        vocab_size: BPE vocabulary (special tokens included); n_positions: context length [tokens].
        n_embd / n_layer / n_head: width, depth, attention heads of the GPT-2 decoder.
    """

    vocab_size: int = 1024
    n_positions: int = 512
    n_embd: int = 128
    n_layer: int = 3
    n_head: int = 4

    def __post_init__(self):
        if self.vocab_size < 300:
            raise ValueError(f"DrivingLMConfig.vocab_size must be >= 300 (256 bytes + specials), got {self.vocab_size}")
        if self.n_embd % self.n_head:
            raise ValueError(f"DrivingLMConfig.n_embd ({self.n_embd}) must be a multiple of n_head ({self.n_head})")
        for name in ("n_positions", "n_embd", "n_layer", "n_head"):
            if getattr(self, name) < 1:
                raise ValueError(f"DrivingLMConfig.{name} must be >= 1")


def train_tokenizer(texts: Iterable[str], vocab_size: int):
    """A byte-level BPE ``PreTrainedTokenizerFast`` trained on ``texts`` with the special tokens and chat template."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=list(SPECIAL),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(list(texts), trainer)
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, bos_token=BOS, eos_token=EOS, pad_token=PAD,
                                   additional_special_tokens=[USER, ASSISTANT])
    fast.chat_template = CHAT_TEMPLATE
    return fast


def build_model(cfg: DrivingLMConfig, tokenizer, seed: int = 0):
    """A randomly initialised GPT-2 decoder of ``cfg`` for ``tokenizer``."""
    import torch
    from transformers import GPT2Config, GPT2LMHeadModel

    torch.manual_seed(seed)
    config = GPT2Config(vocab_size=len(tokenizer), n_positions=cfg.n_positions, n_embd=cfg.n_embd,
                        n_layer=cfg.n_layer, n_head=cfg.n_head, bos_token_id=tokenizer.bos_token_id,
                        eos_token_id=tokenizer.eos_token_id, pad_token_id=tokenizer.pad_token_id)
    return GPT2LMHeadModel(config)


def save_driving_lm(out_dir: str | Path, model, tokenizer, meta: dict) -> Path:
    """Write the checkpoint directory: into a temporary sibling first, then moved into place (a reader never sees
    half a checkpoint); ``meta`` (training settings and measured figures) goes to ``asscg_driving_lm.json``."""
    import os
    import shutil
    import tempfile

    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        model.save_pretrained(str(tmp), safe_serialization=True)
        tokenizer.save_pretrained(str(tmp))
        (tmp / "asscg_driving_lm.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o777 & ~mask)  # mkdtemp makes 0700; a finished checkpoint gets a plain mkdir's mode
        for f in tmp.iterdir():
            os.chmod(f, 0o666 & ~mask)
        old = None
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def config_dict(cfg: DrivingLMConfig) -> dict:
    return asdict(cfg)
