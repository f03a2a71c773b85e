"""Helpers of the served tests: a real ``asscg serve-slow`` process on loopback and a stalling HTTP server process
(accepts, never answers)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[3]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(model_dir: Path, port: int, timeout_s: float = 90.0) -> subprocess.Popen:
    """``asscg serve-slow --model DIR --port P`` in its own process, returned once ``/health`` answers."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    log = tempfile.TemporaryFile()  # a file, not a pipe: a server that logs a lot never blocks on it
    proc = subprocess.Popen([sys.executable, "-m", "asscg.cli", "serve-slow", "--model", str(model_dir), "--port",
                             str(port), "--threads", "1"], cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            raise RuntimeError(f"serve-slow exited with {proc.returncode}: {log.read().decode()[-2000:]}")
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
