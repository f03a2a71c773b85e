"""Helpers of the served tests: a tiny driving LM trained here to answer one fixed valid answer, a real
``asscg serve-slow`` process on loopback, and a stalling HTTP server process (accepts, never answers)."""

from __future__ import annotations

import os
import random
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[3]
ANSWER = '{"lane": "route", "speed_factor": 0.6, "yield": false, "stop": false, "reason": "keep speed"}'


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _variants(prompt: str, n: int, seed: int = 0) -> list[str]:
    """``prompt`` and ``n - 1`` copies with every number redrawn (so the answer does not hinge on the numbers)."""
    rng = random.Random(seed)
    return [prompt] + [re.sub(r"\d+", lambda m: str(rng.randint(0, 99)), prompt) for _ in range(n - 1)]


def tiny_driving_lm(out: Path, prompts: list[str], epochs: int = 12) -> Path:
    """A 1-layer GPT-2 driving LM (the built-in LM's tokenizer, template and format) trained to answer
    :data:`ANSWER` to ``prompts`` (and variants of them with other numbers); a real checkpoint directory."""
    import torch

    from asscg.adapters.nuplan_like.llm.distill import DistillConfig, train_lm
    from asscg.adapters.nuplan_like.llm.driving_lm import DrivingLMConfig, save_driving_lm

    pairs = [{"prompt": v, "answer": ANSWER} for p in prompts for v in _variants(p, 16)]
    cfg = DistillConfig(epochs=epochs, batch_size=4, lr=1e-2,
                        model=DrivingLMConfig(vocab_size=400, n_positions=512, n_embd=32, n_layer=1, n_head=2))
    torch.manual_seed(0)
    model, tok, _ = train_lm(cfg, pairs)
    return save_driving_lm(out, model, tok, {"test": "tiny constant-answer driving LM"})


def start_server(model_dir: Path, port: int, timeout_s: float = 90.0) -> subprocess.Popen:
    """``asscg serve-slow --model DIR --port P`` in its own process, returned once ``/health`` answers."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "asscg.cli", "serve-slow", "--model", str(model_dir), "--port",
                             str(port), "--threads", "1"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"serve-slow exited with {proc.returncode}: {proc.stdout.read().decode()[-2000:]}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=1.0).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    raise RuntimeError(f"serve-slow did not answer on port {port} within {timeout_s} s")


STALL = """
import socket, sys, time
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("127.0.0.1", int(sys.argv[1]))); s.listen(16); print("ready", flush=True)
conns = []
while True:
    c, _ = s.accept(); conns.append(c)  # read nothing, answer nothing
"""


def start_stalling_server(port: int) -> subprocess.Popen:
    """A TCP server that accepts connections and never answers (a hung inference server)."""
    proc = subprocess.Popen([sys.executable, "-c", STALL, str(port)], stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == b"ready"
    return proc


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10)
