"""Why a fixed seed can give other navsim_like rows on another machine: the CPU's vector instruction set.

torch picks its CPU kernels by the instruction set it finds (ATen's own kernels by ``ATEN_CPU_CAPABILITY``, MKL's
GEMM by ``MKL_ENABLE_INSTRUCTIONS``/``MKL_CBWR``, oneDNN's by ``ONEDNN_MAX_CPU_ISA``); kernels of different vector
width sum in another order, so the same training run ends in weights that differ in their last bits. Each
condition below runs in a fresh process with the same seeds, the same data and one torch thread:

* the navsim_like fast branch (a timm ViT, 2 epochs on 10 generated scenes): weights checksum;
* the synthetic gate (SFT + one GRPO round on 6 scenes): weights checksums and its evaluated rows.

The native condition runs twice (same machine, same kernels: identical, the seeds are complete). Under the
AVX2 kernels the weights of both change; the synthetic rows do not, because a gate's greedy Query/Cache/Drop
decisions do not flip on last-bit differences, while a branch that regresses a trajectory passes every bit on
to the PDMS. That is why the synthetic and nuplan_like pipelines (their trained parts are gates; the nuplan
planner's weights are committed) reproduced to the last digit on a new machine and navsim_like, which trains
its branches from scratch in its prepare stage, did not (issue 16: fast 76.64 -> 76.79, slow 77.27 -> 77.14).

    .venv/bin/python bench/isa_determinism.py        # about 3 minutes on 2 cores

Writes ``bench/results/isa_determinism.json``. To make two x86 machines agree, run both under the same kernels,
e.g. ``ATEN_CPU_CAPABILITY=avx2 MKL_CBWR=AVX2 ONEDNN_MAX_CPU_ISA=AVX2`` (slower on an AVX-512 machine).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AVX2 = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "MKL_CBWR": "AVX2",
        "ONEDNN_MAX_CPU_ISA": "AVX2"}
#: The most portable kernels the libraries offer: ATen's scalar kernels, MKL's "compatible" conditional numerical
#: reproducibility branch, oneDNN capped at SSE4.1.
PORTABLE = {"ATEN_CPU_CAPABILITY": "default", "MKL_CBWR": "COMPATIBLE", "ONEDNN_MAX_CPU_ISA": "SSE41"}
CONDITIONS = {"native": {}, "native again": {}, "avx2 kernels": AVX2, "portable kernels": PORTABLE}
SYNTHETIC = ["benchmark.options={n_train: 6, n_val: 2, n_test: 4, slow_work: 2}", "train.seeds=[0]",
             "train.algos=[grpo]", "train.rounds=1", "executor=serial"]

_BRANCH = r"""
import hashlib, pickle, sys, torch
from pathlib import Path
torch.set_num_threads(1)
from asscg.adapters.navsim_like.train_branch import train_branch
scenes = pickle.loads(Path(sys.argv[1]).read_bytes())
stem = train_branch("fast", scenes, Path(sys.argv[2]), epochs=2, batch_size=4, progress=False)
print(torch.backends.cpu.get_cpu_capability(), hashlib.sha256(stem.with_suffix(".safetensors").read_bytes()).hexdigest())
"""

_SCENES = r"""
import pickle, sys
from pathlib import Path
from asscg.adapters.navsim_like.generate import scenes_of_rollout
frames = (10, 30, 50, 70, 90)
scenes = scenes_of_rollout("changing_lane", 3, frames) + scenes_of_rollout("stopping_with_lead", 4, frames)
Path(sys.argv[1]).write_bytes(pickle.dumps(scenes))
"""


def _platform() -> dict:
    """The CPU model, the Python packages whose kernels decide the bits, and their versions."""
    import platform

    import numpy
    import torch

    model = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                  if ln.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() \
        else platform.processor()
    return {"cpu": model, "machine": platform.machine(), "torch": torch.__version__, "numpy": numpy.__version__,
            "native_capability": torch.backends.cpu.get_cpu_capability()}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _run(args: list[str], env: dict[str, str]) -> str:
    proc = subprocess.run(args, cwd=ROOT, env={**os.environ, **env}, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{' '.join(args[:4])} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    return proc.stdout


def condition(name: str, env: dict[str, str], work: Path, scenes: Path) -> dict:
    out = work / name.replace(" ", "_")
    t0 = time.perf_counter()
    capability, branch = _run([sys.executable, "-c", _BRANCH, str(scenes), str(out / "branch")], env).split()
    asscg = [sys.executable, "-m", "asscg.cli"]
    _run([*asscg, "train-rl", "--benchmark", "synthetic", "--out", str(out / "syn"), *SYNTHETIC], env)
    _run([*asscg, "eval", "--out", str(out / "syn"), "executor=serial", "eval.policies=[never,every_3]",
          "eval.learned=[sft,sft_grpo]"], env)
    rows = json.loads((out / "syn" / "results.json").read_text())["rows"]
    return {"env": env, "cpu_capability": capability, "navsim_fast_branch_sha256": branch[:16],
            "synthetic_sft_sha256": _sha(out / "syn" / "models" / "sft_seed0.safetensors")[:16],
            "synthetic_sft_grpo_sha256": _sha(out / "syn" / "models" / "sft_grpo_seed0.safetensors")[:16],
            "synthetic_rows": {r["policy"]: [r["score"], r["query_rate"]] for r in rows},
            "wall_s": round(time.perf_counter() - t0, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "isa_determinism.json"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="asscg-isa-") as tmp:
        work = Path(tmp)
        scenes = work / "scenes.pkl"  # generated once: every condition trains on the same scenes
        _run([sys.executable, "-c", _SCENES, str(scenes)], {})
        scenes_sha = _sha(scenes)[:16]  # the training scenes themselves (numpy's kernels could change them too)
        results = {name: condition(name, env, work, scenes) for name, env in CONDITIONS.items()}
    base = results["native"]
    print("| condition | kernels | navsim branch weights | synthetic SFT / GRPO weights | synthetic rows |")
    print("|---|---|---|---|---|")
    for name, r in results.items():
        same = lambda k: "same" if r[k] == base[k] else "differ"  # noqa: E731
        print(f"| {name} | {r['cpu_capability']} | {r['navsim_fast_branch_sha256']} ({same('navsim_fast_branch_sha256')})"
              f" | {same('synthetic_sft_sha256')} / {same('synthetic_sft_grpo_sha256')} | {same('synthetic_rows')} |")
    Path(args.out).write_text(json.dumps({"command": "python bench/isa_determinism.py", "platform": _platform(),
                                          "scenes_sha256": scenes_sha, "conditions": results}, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
