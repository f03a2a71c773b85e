"""Faults, measured: slow-planner failures and timeouts, killed collections, a killed Ray worker, a full disk.

1. **Slow-planner faults** (nuplan_like, the fast-slow planner under one fixed schedule, default ``every_5``, on the
   first hard20 scene of each type: 14 scenes). The slow planner raises on 10 % and on 50 % of its calls, and
   exceeds ``runtime.timeout_s`` (``--timeout-s``, 0.5 s) on 50 % (it returns twice that late). Faults go through the public runtime
   options (``runtime.fault_rate / fault_kind / fault_delay_s``, ``asscg.core.runtime``), the path a real failure
   takes: each failed call falls back to Cache within the reuse age, else Drop. Reported per condition: episodes
   completed, the row's ``slow_fallbacks``, its score and the cost against the fault-free run. The timeout row
   fails the same calls as the 50 % raise row (the choice is a function of the episode and frame only), so it
   differs from it only by real calls that exceed the timeout on a loaded machine; the control row (the same
   timeout, nothing injected) counts those.
2. **SIGKILL x 3, then resume** (synthetic ``asscg collect``, local executor): killed at three random points
   (after 1-3 more shards, plus 0-0.5 s), then run to the end; compared with an uninterrupted run by episode ids,
   rows (``asscg.core.data.episode_digest``) and shard checksums.
3. **A Ray worker SIGKILLed** while it runs an episode (synthetic collect, ``executor=ray``): rows against the
   local executor's.
4. **The disk fills up** during a collection (a 2 MiB tmpfs, root only; skipped otherwise): the error, whether the
   shards already written verify and match, and whether the rerun after freeing space completes the log exactly.

    .venv/bin/python bench/faults.py                       # the issue's set (14 nuplan scenes); 9.2 min on 2 cores
    .venv/bin/python bench/faults.py --types 6 --workers 2 # fewer scenes (the table and JSON say so)

Writes ``bench/results/faults.json`` (``--out``) and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COLLECT_ARGS = ["benchmark.options={n_train: 8, n_val: 2, n_test: 2, n_frames: 60}", "collect.strides=[1,5]",
                "collect.chunk=2"]
TIMED_COLUMNS = ("slow_compute_s",)  # the slow planner's measured compute time [s]: differs between runs
CONDITIONS = {  # name -> runtime overrides
    "fault-free": {},
    "raise 10 %": {"fault_rate": 0.1, "fault_kind": "raise"},
    "raise 50 %": {"fault_rate": 0.5, "fault_kind": "raise"},
    "timeout 50 %": {"fault_rate": 0.5, "fault_kind": "delay"},  # + timeout_s, fault_delay_s = 2 x timeout_s
    # control: the same timeout, nothing injected: counts real calls slower than the timeout on this machine
    "timeout only (control)": {},
}


# -- 1. slow-planner faults ---------------------------------------------------------------------------------

def slow_faults(args, work: Path) -> dict:
    from asscg.core.config import load_config
    from asscg.core.pipeline import PipelineConfig, Run, evaluate

    split = "hard20"
    if args.types:  # fewer scenes: a manifest of the first hard20 scene of the first N types (same scene ids)
        data = json.loads((ROOT / "configs" / "nuplan_like" / "manifests" / "hard20.json").read_text())
        types = list(dict.fromkeys(sc["scenario_type"] for sc in data["scenes"]))[: args.types]
        data["scenes"] = [sc for sc in data["scenes"] if sc["scenario_type"] in types]
        split = str(work / "hard20_first_types.json")
        Path(split).write_text(json.dumps(data))
    rows = {}
    for name, runtime in CONDITIONS.items():
        if name.startswith("timeout"):
            runtime = {**runtime, "timeout_s": args.timeout_s,
                       **({"fault_delay_s": 2 * args.timeout_s} if runtime.get("fault_kind") == "delay" else {})}
        overrides = [f"executor={args.executor}", f"workers={args.workers}", "eval.max_per_type=1"] + [
            f"runtime.{k}={v}" for k, v in runtime.items()]
        cfg = load_config(PipelineConfig, ROOT / "configs" / "nuplan_like" / "quick.yaml", overrides)
        run = Run(cfg, work / f"nuplan_{name.replace(' ', '').replace('%', 'pct')}")
        try:
            t0 = time.perf_counter()
            res = evaluate(run, split=split, policies=[args.policy], learned=[], planners=[])
            wall = time.perf_counter() - t0
        finally:
            run.close()
        row = res["rows"][0]
        rows[name] = {"runtime": runtime, "score": row["score"], "n_scenes": row["n_scenes"],
                      "n_failed": row["n_failed"], "slow_fallbacks": row["slow_fallbacks"],
                      "slow_fallback_reasons": row["slow_fallback_reasons"], "query_rate": row["query_rate"],
                      "per_type": row["per_type"], "wall_s": wall}
        print(f"  {name}: score {row['score']:.2f}, fallbacks {row['slow_fallbacks']}, {wall:.0f} s", flush=True)
    clean = rows["fault-free"]["score"]
    for r in rows.values():
        r["score_cost"] = clean - r["score"]
    return {"policy": args.policy, "split": "hard20", "scenes": "first scene per type"
            + (f", first {args.types} types only (--types)" if args.types else " (14 types)"), "rows": rows}


# -- 2-4. collection drills ---------------------------------------------------------------------------------

def _collect(out: Path, *extra: str, **kw) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "asscg.cli", "collect", "--benchmark", "synthetic", "--out", str(out),
           *COLLECT_ARGS, *extra]
    return subprocess.Popen(cmd, cwd=ROOT, **kw)


def _n_logged(log_dir: Path) -> int:
    try:
        return json.loads((log_dir / "manifest.json").read_text())["n_episodes"]
    except (OSError, ValueError, KeyError):
        return 0


def _log_state(log_dir: Path) -> dict:
    """ids (with duplicates), digests and the shard checksums of a log."""
    from asscg.core.data import episode_digest, read_episodes, verify_log

    import pyarrow.parquet as pq

    verify_log(log_dir)
    eps = read_episodes(log_dir)
    manifest = json.loads((log_dir / "manifest.json").read_text())
    tables = [pq.read_table(log_dir / s["file"]) for s in manifest["shards"]]
    return {"ids": [e.episode_id for e in eps], "digests": {e.episode_id: episode_digest(e) for e in eps},
            "shards": [s["sha256"] for s in manifest["shards"]],
            "untimed": [t.drop_columns([c for c in TIMED_COLUMNS if c in t.column_names]) for t in tables]}


def _compare(got: dict, want: dict) -> dict:
    ids, ref = got["ids"], set(want["ids"])
    return {"expected": len(ref), "got": len(ids), "lost": len(ref - set(ids)),
            "duplicated": len(ids) - len(set(ids)), "extra": len(set(ids) - ref),
            "rows_equal": got["digests"] == want["digests"],
            "shards_byte_identical": f"{sum(a == b for a, b in zip(got['shards'], want['shards']))}"
                                     f"/{len(want['shards'])}",
            "shards_equal_but_timing": f"{sum(a.equals(b) for a, b in zip(got['untimed'], want['untimed']))}"
                                       f"/{len(want['untimed'])}"}


def kill_drill(work: Path, reference: dict, seed: int) -> dict:
    rng = random.Random(seed)
    out = work / "killed"
    log_dir = out / "logs" / "schedules"
    kills = []
    for _ in range(3):
        before = _n_logged(log_dir)
        proc = _collect(out, "executor=local", "workers=1", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        target, extra_s = before + 2 * rng.randint(1, 3), rng.uniform(0.0, 0.5)
        while _n_logged(log_dir) < target and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(extra_s)
        proc.send_signal(signal.SIGKILL)
        code = proc.wait()
        kills.append({"after_episodes": _n_logged(log_dir), "killed": code == -signal.SIGKILL})
    resumed = _collect(out, "executor=local", "workers=1", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert resumed.wait() == 0
    return {"kills": kills, **_compare(_log_state(log_dir), reference)}


def ray_drill(work: Path, reference: dict) -> dict:
    out = work / "ray"
    log_dir = out / "logs" / "schedules"
    proc = _collect(out, "executor=ray", "workers=2", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = None
    while killed is None and proc.poll() is None:
        ps = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
        busy = [int(line.split()[0]) for line in ps.splitlines() if "ray::_ray_job" in line]
        if busy and _n_logged(log_dir) >= 2:
            killed = busy[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    code = proc.wait()
    res = {"worker_killed": killed is not None, "exit_code": code}
    return {**res, **(_compare(_log_state(log_dir), reference) if code == 0 else {})}


def disk_drill(work: Path, reference: dict) -> dict:
    mnt = work / "disk"
    mnt.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True)
    if mounted.returncode != 0:
        return {"skipped": f"cannot mount a tmpfs: {mounted.stderr.decode().strip()}"}
    try:
        st = os.statvfs(mnt)
        (mnt / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 160 * 1024))
        out = mnt / "run"
        proc = _collect(out, "executor=serial", stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        err = proc.communicate()[1]
        error = next((line for line in err.splitlines() if line.startswith("error:")), "")
        log_dir = out / "logs" / "schedules"
        kept = _log_state(log_dir)
        res = {"exit_code": proc.returncode, "error": error, "episodes_kept": len(kept["ids"]),
               "kept_verify_and_match": all(reference["digests"][k] == v for k, v in kept["digests"].items())}
        (mnt / "filler").unlink()
        code = _collect(out, "executor=serial", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).wait()
        return {**res, "rerun_exit_code": code, **_compare(_log_state(log_dir), reference)}
    finally:
        subprocess.run(["umount", "-l", str(mnt)])


# -- report -------------------------------------------------------------------------------------------------

def print_tables(res: dict) -> None:
    s = res.get("slow_faults")
    if s:
        print(f"\nSlow-planner faults: nuplan_like fast-slow planner, {s['policy']}, {s['split']}, {s['scenes']}")
        print("| condition | episodes completed | slow fallbacks (by reason) | query % | score | cost vs fault-free |")
        print("|---|---:|---:|---:|---:|---:|")
        for name, r in s["rows"].items():
            why = ", ".join(f"{k} {v}" for k, v in r["slow_fallback_reasons"].items())
            print(f"| {name} | {r['n_scenes'] - r['n_failed']}/{r['n_scenes']} | {r['slow_fallbacks']}"
                  f"{f' ({why})' if why else ''} | {100 * r['query_rate']:.1f} | {r['score']:.2f} | "
                  f"{r['score_cost']:+.2f} |")
    drills = [(k, res[k]) for k in ("sigkill_x3", "ray_worker_killed", "disk_full") if k in res]
    if drills:
        print("\nCollection drills (synthetic collect, 24 episodes in 12 shards) against an uninterrupted run:")
        print("| drill | expected | got | lost | duplicated | rows equal | shards equal (but timing) | "
              "shards byte-identical |")
        print("|---|---:|---:|---:|---:|---|---|---|")
        for name, d in drills:
            if "skipped" in d:
                print(f"| {name} | skipped: {d['skipped']} |")
                continue
            print(f"| {name} | {d.get('expected', '-')} | {d.get('got', '-')} | {d.get('lost', '-')} | "
                  f"{d.get('duplicated', '-')} | {d.get('rows_equal', '-')} | {d.get('shards_equal_but_timing', '-')} "
                  f"| {d.get('shards_byte_identical', '-')} |")
        print("(rows compared by episode_digest, which leaves out the measured slow_compute_s; shards are "
              "byte-identical only up to that column)")
        if "disk_full" in res and "error" in res["disk_full"]:
            d = res["disk_full"]
            print(f"\ndisk full: exit {d['exit_code']}, {d['episodes_kept']} episodes kept (verify and match: "
                  f"{d['kept_verify_and_match']}); {d['error']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "faults.json"))
    parser.add_argument("--policy", default="every_5", help="the fixed schedule row of the slow-fault runs")
    parser.add_argument("--types", type=int, default=None,
                        help="only the first N scenario types' first hard20 scene (default: all 14)")
    parser.add_argument("--timeout-s", type=float, default=0.5,
                        help="runtime.timeout_s of the timeout rows [s]; the injected delay is twice it. Leave a "
                             "margin over the slow planner's real call time (0.17 s at load 6 on 2 cores)")
    parser.add_argument("--executor", default="local")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=18, help="seed of the random kill points")
    parser.add_argument("--skip", default="", help="comma-separated: slow, kill, ray, disk")
    args = parser.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    from asscg.core.io import atomic_write_json

    res: dict = {"command": " ".join(sys.argv[1:]) or "(defaults)"}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="asscg-faults-") as tmp:
        work = Path(tmp)
        if "slow" not in skip:
            print("slow-planner faults (nuplan_like) ...", flush=True)
            res["slow_faults"] = slow_faults(args, work)
        if {"kill", "ray", "disk"} - skip:
            print("uninterrupted reference collection ...", flush=True)
            assert _collect(work / "ref", "executor=local", "workers=1", stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL).wait() == 0
            reference = _log_state(work / "ref" / "logs" / "schedules")
            if "kill" not in skip:
                print("SIGKILL x 3 ...", flush=True)
                res["sigkill_x3"] = kill_drill(work, reference, args.seed)
            if "ray" not in skip:
                print("killed Ray worker ...", flush=True)
                res["ray_worker_killed"] = ray_drill(work, reference)
            if "disk" not in skip:
                print("full disk ...", flush=True)
                res["disk_full"] = disk_drill(work, reference)
    res["wall_s"] = time.perf_counter() - t0
    atomic_write_json(args.out, res)
    print_tables(res)
    print(f"\nwrote {args.out} ({res['wall_s'] / 60:.1f} min)")


if __name__ == "__main__":
    main()
