"""Gate-decision latency against context length, per backbone (GitHub issue 6).

For the gate with each backbone -- rwkv7 recurrent step (the default fused inference path, the same through
TorchScript, and the reference path as the "before" row), transformer with KV cache, transformer full
recompute, and mlp -- at default sizes, measure one gate decision (``GateNetwork.step``: pooling + features +
backbone + heads; batch 1, 32 tokens of width 64, guidance latent of width 32) at the last frame of contexts L.
The state at frame L-1 is built by stepping L-1 frames; the L-th decision is then timed repeatedly from that
same state (``step`` never modifies its input state, so every repetition starts from the identical state).
Timings are interleaved round-robin over all variants and L so that background load on a shared machine hits
every row alike.

    python bench/gate_latency.py --out gate_latency.json [--quick]
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from asscg.core.gate import GateConfig, GateNetwork  # noqa: E402
from asscg.core.gate_io import GateFrame  # noqa: E402

LENGTHS = (1, 10, 50, 150, 500, 1000)
TOKENS, TOKEN_DIM, GUIDANCE_DIM, N_ACTIONS = 32, 64, 32, 3

# (row name, mode, backbone, GateConfig overrides)
VARIANTS = [
    ("rwkv7", "step", "rwkv7", {}),
    ("rwkv7", "step_fused_script", "rwkv7", {"backbone_kwargs": {"script_step": True}}),
    ("rwkv7", "step_reference", "rwkv7", {"backbone_kwargs": {"fused_step": False}}),
    ("transformer", "kv_cache", "transformer", {"backbone_kwargs": {"step_mode": "kv_cache"}}),
    ("transformer", "recompute", "transformer", {"backbone_kwargs": {"step_mode": "recompute"}}),
    ("mlp", "step", "mlp", {}),
]


def _frames(n: int, seed: int = 0) -> list[GateFrame]:
    g = torch.Generator().manual_seed(seed)
    return [
        GateFrame(
            tokens=torch.randn(1, TOKENS, TOKEN_DIM, generator=g),
            mask=torch.ones(1, TOKENS, dtype=torch.bool),
            buffer=torch.randn(1, GUIDANCE_DIM, generator=g),
            dt=torch.tensor([float(t % 10)]),
            cues=torch.zeros(1, 0),
        )
        for t in range(n)
    ]


def _build(backbone: str, overrides: dict, sizes: dict | None = None) -> GateNetwork:
    torch.manual_seed(0)
    cfg = GateConfig(backbone=backbone, **{**(sizes or {}), **overrides})
    return GateNetwork(cfg, TOKEN_DIM, GUIDANCE_DIM, 0, N_ACTIONS).eval()


def _states(net: GateNetwork, frames: list[GateFrame], lengths) -> dict[int, tuple]:
    """State before the L-th decision for each L, by stepping L-1 frames (incrementally across L)."""
    out, state, t = {}, net.initial_state(1), 0
    recompute = getattr(net.backbone, "step_mode", "") == "recompute"
    for L in sorted(lengths):
        if recompute:
            # The recompute state is just the backbone-input history; stepping would cost O(L^3) to build it.
            hist = [net.in_proj(net.features(f.tokens, f.mask, f.buffer, f.dt, f.cues)) for f in frames[: L - 1]]
            out[L] = (torch.stack(hist, 1),) if hist else net.initial_state(1)
            continue
        while t < L - 1:
            _, _, state = net.step(frames[t], state)
            t += 1
        out[L] = state
    return out


def _time(cases: list, warmup: int, reps: int) -> list[list[float]]:
    """Round-robin over every (variant, L) case per repetition, so that load drift on a shared machine hits all
    variants and lengths alike. ``cases``: (net, frame, state, every) -- timed on every ``every``-th round."""
    for net, frame, state, _ in cases:
        for _ in range(warmup):
            net.step(frame, state)
    samples: list[list[float]] = [[] for _ in cases]
    for rep in range(reps):
        last_net = None
        for i, (net, frame, state, every) in enumerate(cases):
            if rep % every:
                continue
            if net is not last_net:  # one untimed call after switching networks: reload its weights into cache
                net.step(frame, state)
                last_net = net
            t0 = time.perf_counter_ns()
            net.step(frame, state)
            samples[i].append((time.perf_counter_ns() - t0) / 1e6)
    return samples


def _p90(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(0.9 * (len(xs) - 1))))]


def run(quick: bool, threads: list[int], lengths: list[int], sizes: dict | None = None) -> dict:
    """``sizes``: GateConfig fields for every variant (e.g. a preset's d_model and n_layers; default sizes if None)."""
    warmup, reps = (3, 24) if quick else (10, 150)
    frames = _frames(max(lengths))
    params: dict[str, int] = {}
    cases, keys = [], []
    torch.set_num_threads(1)  # building states: threads only contend at these sizes
    for name, mode, backbone, overrides in VARIANTS:
        net = _build(backbone, overrides, sizes)  # outside inference_mode: ordinary parameters, as in deployment
        params[name] = sum(p.numel() for p in net.backbone.parameters())
        with torch.inference_mode():
            for L, state in sorted(_states(net, frames, lengths).items()):
                # Recompute at long L costs tens of ms per call: every third round keeps the run short.
                cases.append((net, frames[L - 1], state, 3 if mode == "recompute" else 1))
                keys.append((name, mode, L))
    rows = []
    with torch.inference_mode():
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            gc.collect()
            gc.disable()
            try:
                samples = _time(cases, warmup, reps)
            finally:
                gc.enable()
            for (name, mode, L), (net, frame, state, _), xs in zip(keys, cases, samples):
                _, _, after = net.step(frame, state)
                rows.append(
                    {
                        "backbone": name,
                        "mode": mode,
                        "L": L,
                        "threads": n_threads,
                        "median_ms": round(statistics.median(xs), 4),
                        "p90_ms": round(_p90(xs), 4),
                        "state_bytes": net.backbone.state_nbytes(after),
                    }
                )
    rows.sort(key=lambda r: (r["threads"], [v[:2] for v in VARIANTS].index((r["backbone"], r["mode"])), r["L"]))
    return {"torch_version": torch.__version__, "threads": threads, "rows": rows, "params": params,
            "ratios": _ratios(rows, min(threads))}


def _ratios(rows: list[dict], n_threads: int) -> dict:
    med = {(r["backbone"], r["mode"], r["L"]): r["median_ms"] for r in rows if r["threads"] == n_threads}

    def ratio(a, b):
        return round(med[a] / med[b], 3) if a in med and b in med else None

    return {
        "rwkv7_step_L1000_over_L10": ratio(("rwkv7", "step", 1000), ("rwkv7", "step", 10)),
        "transformer_recompute_L1000_over_L10": ratio(
            ("transformer", "recompute", 1000), ("transformer", "recompute", 10)
        ),
        "transformer_kvcache_L1000_over_L10": ratio(("transformer", "kv_cache", 1000), ("transformer", "kv_cache", 10)),
        "transformer_recompute_over_rwkv7_at_L150": ratio(("transformer", "recompute", 150), ("rwkv7", "step", 150)),
    }


def _table(result: dict) -> str:
    head = f"{'backbone':<12} {'mode':<15} {'L':>5} {'thr':>3} {'median ms':>10} {'p90 ms':>9} {'state bytes':>12}"
    lines = [head, "-" * len(head)]
    for r in result["rows"]:
        lines.append(
            f"{r['backbone']:<12} {r['mode']:<15} {r['L']:>5} {r['threads']:>3} {r['median_ms']:>10.3f} "
            f"{r['p90_ms']:>9.3f} {r['state_bytes']:>12,}"
        )
    lines.append("")
    lines.append("params: " + ", ".join(f"{k}={v:,}" for k, v in result["params"].items()))
    lines.append(f"ratios ({min(result['threads'])} thread): {json.dumps(result['ratios'])}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (< 1 minute)")
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    ap.add_argument("--lengths", default=",".join(map(str, LENGTHS)), help="comma-separated context lengths L")
    ap.add_argument("--gate", default="", help="GateConfig sizes for every variant, e.g. d_model=64,n_layers=2,"
                    "head_size=16,pool_hidden=64 (the nuplan_like presets' gate); default: GateConfig's")
    args = ap.parse_args(argv)
    sizes = {k: int(v) for k, v in (kv.split("=") for kv in args.gate.split(",") if kv)}
    threads = [int(x) for x in args.threads.split(",")]
    lengths = [int(x) for x in args.lengths.split(",")]
    if min(lengths) < 1:
        ap.error("--lengths must be >= 1")
    result = run(args.quick, threads, lengths, sizes)
    result["gate_sizes"] = sizes
    print(_table(result))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
