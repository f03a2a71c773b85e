"""The ``asscg`` command line: thin wrappers that parse a config + overrides and call library functions.

Every command takes ``--config FILE`` (default: the benchmark's quick preset ``configs/<benchmark>/quick.yaml``),
``--out DIR`` and trailing ``key=value`` overrides (``rl.lambda_call=0.01 train.seeds=[0,1,2]``), and writes the
resolved config into ``DIR/config.yaml``.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any, Optional

import click
import typer

from .core.config import ConfigError, load_config

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Learned Query/Cache/Drop gating of a slow planner: collect, train, evaluate, compare.")
log = logging.getLogger("asscg")

CONFIG_OPT = typer.Option(None, "--config", "-c", help="YAML config; default configs/<benchmark>/quick.yaml")
OUT_OPT = typer.Option(..., "--out", "-o", help="output directory")
BENCH_OPT = typer.Option(None, "--benchmark", "-b", help="benchmark name or plug-in spec (overrides the config)")
EXEC_OPT = typer.Option(None, "--executor", help="local | ray | serial")
THREADS_OPT = typer.Option(1, "--threads", help="torch threads in this process (workers always use 1)")
OVERRIDES = typer.Argument(None, help="key=value config overrides")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _default_config(benchmark: str | None) -> Path | None:
    if benchmark is None:
        return None
    path = Path("configs") / benchmark / "quick.yaml"
    return path if path.is_file() else None


def _pipeline_config(config: Optional[Path], benchmark: Optional[str], executor: Optional[str],
                     overrides: Optional[list[str]], extra: Optional[list[str]] = None):
    from .core.pipeline import PipelineConfig

    overrides = list(overrides or []) + list(extra or [])
    if benchmark:
        overrides.insert(0, f"benchmark.name={benchmark}")
    if executor:
        overrides.append(f"executor={executor}")
    path = config or _default_config(benchmark)
    try:
        return load_config(PipelineConfig, path, overrides)
    except ConfigError as exc:
        _fail(str(exc))


def _setup(threads: int) -> None:
    import torch

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    torch.set_num_threads(max(1, threads))


def _run(cfg, out: Path):
    from .core.pipeline import Run

    try:
        return Run(cfg, out)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))


@app.command("list")
def list_cmd(kind: str = typer.Argument("all", help="benchmarks | adapters | policies | backbones | all")):
    """List registered plug-ins."""
    from .core.backbones import BACKBONES
    from .core.registry import ADAPTERS, BENCHMARKS, POLICIES

    tables = {"benchmarks": BENCHMARKS.names(), "adapters": ADAPTERS.names(), "policies": POLICIES.names(),
              "backbones": sorted(BACKBONES)}
    if kind != "all" and kind not in tables:
        _fail(f"unknown kind {kind!r}; choose from {', '.join(tables)} or all")
    for name, entries in tables.items():
        if kind in ("all", name):
            typer.echo(f"{name}: {', '.join(entries) or '(none)'}")


@app.command()
def collect(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
            executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT, overrides: Optional[list[str]] = OVERRIDES):
    """Roll every training scene out under each fixed stride and Never (the SFT label source); resumable."""
    from .core.pipeline import collect_schedules

    cfg = _pipeline_config(config, benchmark, executor, overrides)
    _setup(threads)
    run = _run(cfg, out)
    try:
        episodes = collect_schedules(run)
    finally:
        run.close()
    typer.echo(f"{len(episodes)} schedule episodes in {out / 'logs' / 'schedules'}")


@app.command("train-sft")
def train_sft_cmd(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
                  executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT,
                  overrides: Optional[list[str]] = OVERRIDES):
    """SFT of one gate per training seed on the best fixed schedule of each scene (collects it if missing)."""
    from .core.pipeline import collect_schedules, train_sft_stage

    cfg = _pipeline_config(config, benchmark, executor, overrides)
    _setup(threads)
    run = _run(cfg, out)
    try:
        schedules = collect_schedules(run)
        for seed in cfg.train.seeds:
            typer.echo(f"sft seed {seed}: {train_sft_stage(run, schedules, seed)}")
    finally:
        run.close()


@app.command("train-rl")
def train_rl_cmd(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
                 executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT,
                 overrides: Optional[list[str]] = OVERRIDES):
    """Rounds of behaviour rollouts + offline RL from the SFT gates (``algo=grpo|ppo``, default: train.algos)."""
    from .core.pipeline import collect_schedules, train_rl_stage, train_sft_stage

    algo = None
    rest = []
    for item in overrides or []:
        if item.startswith("algo="):
            algo = item.split("=", 1)[1]
        else:
            rest.append(item)
    cfg = _pipeline_config(config, benchmark, executor, rest)
    algos = [algo] if algo else list(cfg.train.algos)
    for a in algos:
        if a not in ("grpo", "ppo"):
            _fail(f"algo must be grpo or ppo, got {a!r}")
    _setup(threads)
    run = _run(cfg, out)
    try:
        schedules = None
        for seed in cfg.train.seeds:
            if not run.ckpt("sft", seed).with_suffix(".json").exists():
                schedules = schedules or collect_schedules(run)
                train_sft_stage(run, schedules, seed)
            for a in algos:
                typer.echo(f"{a} seed {seed}: {train_rl_stage(run, a, seed)}")
    finally:
        run.close()


@app.command("eval")
def eval_cmd(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
             executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT,
             split: Optional[str] = typer.Option(None, "--split", help="evaluation split"),
             policy: Optional[str] = typer.Option(None, "--policy", help="comma-separated policy rows"),
             learned: Optional[str] = typer.Option(None, "--learned", help="comma-separated learned rows ('' = none)"),
             planner: Optional[str] = typer.Option(None, "--planner", help="comma-separated reference planners"),
             max_per_type: Optional[int] = typer.Option(None, "--max-per-type", help="first N scenes per type"),
             manifest: Optional[Path] = typer.Option(None, "--manifest", help="scene manifest (benchmark format)"),
             models: Optional[Path] = typer.Option(None, "--models", help="run dir whose models/ to evaluate"),
             save_episodes: bool = typer.Option(False, "--save-episodes", help="write OUT/episodes/<row>/*.parquet"),
             overrides: Optional[list[str]] = OVERRIDES):
    """Evaluate policy rows (and trained gates found in the run dir) into ``OUT/results.json``."""
    if benchmark == "navsim_like":  # one-shot benchmark: its own rows (asscg.adapters.navsim_like.run)
        _navsim_eval(out, split or "navtest", models, threads)
        return
    from .core.pipeline import evaluate
    from .core.report import plot_score_vs_compute, print_results

    extra = []
    if max_per_type is not None:
        extra.append(f"eval.max_per_type={max_per_type}")
    if save_episodes:
        extra.append("eval.save_episodes=true")
    if manifest is not None:
        if not manifest.is_file():
            _fail(f"manifest {manifest} does not exist")
        split = str(manifest)  # benchmarks accept a manifest path wherever they accept a split name
    cfg = _pipeline_config(config, benchmark, executor, overrides, extra)
    _setup(threads)
    run = _run(cfg, out)
    if models is not None:
        run.models_dir = Path(models) / "models"
    try:
        pols = None if policy is None else [p for p in policy.split(",") if p]
        lrn = None if learned is None else [p for p in learned.split(",") if p]
        planners = None if planner is None else [p for p in planner.split(",") if p]
        results = evaluate(run, split=split, policies=pols, learned=lrn, planners=planners)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))
    finally:
        run.close()
    print_results(results, per_type=True)
    plot_score_vs_compute(results, out / "score_vs_compute.png")
    typer.echo(f"wrote {out / 'results.json'}")


@app.command()
def demo(out: Path = OUT_OPT, benchmark: str = typer.Option("synthetic", "--benchmark", "-b"),
         config: Optional[Path] = CONFIG_OPT, executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT,
         overrides: Optional[list[str]] = OVERRIDES):
    """The full pipeline on a benchmark's quick preset: schedules -> SFT -> behaviour rollouts -> RL -> eval."""
    if benchmark == "navsim_like":
        _navsim_demo(out, threads, overrides, config)
        return
    from .core.pipeline import run_pipeline
    from .core.report import markdown_table, plot_score_vs_compute, print_results

    cfg = _pipeline_config(config, benchmark, executor, overrides)
    _setup(threads)
    try:
        results = run_pipeline(cfg, out)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))
    print_results(results, per_type=True)
    plot_score_vs_compute(results, out / "score_vs_compute.png")
    (out / "results.md").write_text(markdown_table(results) + "\n")
    typer.echo(f"wrote {out / 'results.json'}")


@app.command()
def compare(results: list[Path] = typer.Argument(..., help="results.json files"), out: Path = OUT_OPT,
            rows: Optional[str] = typer.Option(None, "--rows", help="comma-separated row names to keep")):
    """Put the rows of several results files (same benchmark and split) into one table and one plot."""
    from .core.io import atomic_write_json
    from .core.report import markdown_table, plot_score_vs_compute, print_results

    merged: dict[str, Any] | None = None
    keep = None if rows is None else set(rows.split(","))
    for path in results:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            _fail(f"{path}: cannot read results ({exc})")
        if merged is None:
            merged = {"benchmark": data["benchmark"], "split": data["split"], "rows": []}
        elif (data["benchmark"], data["split"]) != (merged["benchmark"], merged["split"]):
            _fail(f"{path}: benchmark/split {data['benchmark']}/{data['split']} differs from "
                  f"{merged['benchmark']}/{merged['split']}")
        tag = Path(path).parent.name
        for r in data["rows"]:
            if keep is None or r["policy"] in keep:
                merged["rows"].append({**r, "policy": r["policy"] if len(results) == 1 else f"{tag}:{r['policy']}"})
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "compare.json", merged)
    (out / "compare.md").write_text(markdown_table(merged) + "\n")
    plot_score_vs_compute(merged, out / "score_vs_compute.png")
    print_results(merged)


@app.command()
def render(out: Path = typer.Option(..., "--out", "-o", help="output video (.gif, or .mp4 with ffmpeg)"),
           benchmark: str = typer.Option("nuplan_like", "--benchmark", "-b"),
           scene: str = typer.Option(..., "--scene", help="scene id TYPE/SEED, e.g. changing_lane/3"),
           planner: str = typer.Option("idm", "--planner", help="reference planner"),
           frames: Optional[int] = typer.Option(None, "--frames", help="render only the first N frames")):
    """Top-down video of one episode of a reference planner."""
    if benchmark == "navsim_like":
        from .adapters.navsim_like.render import render_scene

        typer.echo(f"wrote {render_scene(scene, out, models=None if planner == 'idm' else Path(planner))}")
        return
    if benchmark != "nuplan_like":
        _fail(f"render supports nuplan_like and navsim_like, got {benchmark!r}")
    if "/" not in scene:
        _fail(f"--scene must be TYPE/SEED, got {scene!r}")
    stype, seed = scene.rsplit("/", 1)
    try:
        seed_i = int(seed)
    except ValueError:
        _fail(f"--scene seed must be an integer, got {seed!r}")
    from .adapters.nuplan_like.tools.render import render_episode

    path = render_episode(stype, seed_i, planner, out, n_frames=frames)
    typer.echo(f"wrote {path}")


@app.command()
def grid(out: Path = OUT_OPT, benchmark: str = typer.Option("nuplan_like", "--benchmark", "-b"),
         split: str = typer.Option("hard20", "--split", help="split name, manifest path or seeds:N"),
         max_per_type: Optional[int] = typer.Option(None, "--max-per-type", help="first N scenes per type"),
         executor: str = typer.Option("local", "--executor", help="local | ray | serial"),
         workers: int = typer.Option(1, "--workers", help="executor workers"),
         threads: int = THREADS_OPT):
    """Fixed-schedule grid: every scene under every_K (K in 1,3,5,10,20,50,100), never, first_then_cache (resumes)."""
    if benchmark != "nuplan_like":
        _fail(f"grid supports nuplan_like for now, got {benchmark!r}")
    from .adapters.nuplan_like.fastslow.training import split_scenes
    from .adapters.nuplan_like.tools.grid import print_summary, run_grid

    _setup(threads)
    try:
        scenes = split_scenes(split, max_per_type)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))
    summary = run_grid(scenes, out, executor=executor, workers=workers)
    print_summary(summary)
    typer.echo(f"wrote {out / 'grid.parquet'} and {out / 'grid_summary.json'}")


@app.command()
def intervals(scene: Optional[list[str]] = typer.Option(None, "--scene", help="TYPE/SEED (repeatable)"),
              out: Path = typer.Option(Path("intervals"), "--out", "-o", help="output directory"),
              split: Optional[str] = typer.Option(None, "--split", help="analyse a split instead of --scene"),
              max_per_type: Optional[int] = typer.Option(None, "--max-per-type", help="first N scenes per type"),
              base: str = typer.Option("every_10", "--base", help="base schedule (policy row)"),
              tau_sim: float = typer.Option(0.95, "--tau-sim", help="equivalence threshold (cosine)"),
              tau_perf: float = typer.Option(1.0, "--tau-perf", help="failure threshold [score points]"),
              every: int = typer.Option(5, "--every", help="candidate frame spacing [frames]"),
              executor: str = typer.Option("local", "--executor", help="serial | local | ray"),
              workers: int = typer.Option(1, "--workers", help="parallel scenes"),
              timelines: bool = typer.Option(True, "--timelines/--no-timelines", help="draw one PNG per scene"),
              prune: bool = typer.Option(False, "--prune/--no-prune",
                                         help="skip rollouts that cannot be failures (their delta is NaN)"),
              reuse: Optional[Path] = typer.Option(None, "--reuse",
                                                   help="earlier --out whose deltas to take over (coarser --every)"),
              threads: int = THREADS_OPT):
    """Equivalent / effective / failure intervals of episodes (paper 3.2); prints them and draws timelines.

    Scenes are analysed through the executor and each is saved to OUT/scenes/ when done, so a rerun resumes;
    ``--reuse`` refines an earlier run's candidate grid at the cost of the new candidates only."""
    from .adapters.nuplan_like.tools.intervals import (IntervalConfig, analyse_scenes, draw_timeline,
                                                       format_intervals, save)
    from .core.protocols import Scenario

    _setup(threads)
    scenes = []
    for item in scene or []:
        if "/" not in item:
            _fail(f"--scene must be TYPE/SEED, got {item!r}")
        stype, seed = item.rsplit("/", 1)
        try:
            scenes.append(Scenario(item, stype, int(seed)))
        except ValueError:
            _fail(f"--scene seed must be an integer, got {seed!r}")
    if split:
        from .adapters.nuplan_like.fastslow.training import split_scenes

        scenes += split_scenes(split, max_per_type)
    if not scenes:
        _fail("give --scene TYPE/SEED or --split NAME")
    try:
        cfg = IntervalConfig(base=base, tau_sim=tau_sim, tau_perf=tau_perf, every=every, prune=prune)
        results = analyse_scenes(scenes, out, cfg, executor=executor, workers=workers, reuse=reuse)
    except ValueError as exc:
        _fail(str(exc))
    for res in results:
        typer.echo(format_intervals(res))
        if timelines:
            png = draw_timeline(res, out / f"{res.scene_id.replace('/', '_')}_timeline.png")
            typer.echo(f"  timeline: {png}")
    stats = save(results, out, tau_perf)
    typer.echo(f"{stats['scenes_with_failure']}/{stats['n_scenes']} scenes with a failure interval "
               f"({100 * stats['fraction_with_failure']:.0f} %); wrote {out / 'intervals.json'}")


# -- navsim_like (one-shot) ---------------------------------------------------------------------------------

def _navsim_preset(overrides, config: Optional[Path] = None) -> str:
    """The navsim_like preset: ``preset=NAME`` override, else the config's benchmark.options.preset, else quick."""
    from .adapters.navsim_like.run import PRESETS

    preset = "quick"
    if config is not None:
        import yaml

        preset = ((yaml.safe_load(Path(config).read_text()) or {}).get("benchmark", {}).get("options", {})
                  .get("preset", preset))
    for item in overrides or []:
        if item.startswith("preset="):
            preset = item.split("=", 1)[1]
    if preset not in PRESETS:
        _fail(f"navsim_like preset must be one of {sorted(PRESETS)}, got {preset!r}")
    return preset


def _navsim_print(results: dict) -> None:
    from .core.report import print_results

    print_results(results)
    typer.echo(json.dumps(results["meta"]))


def _navsim_eval(out: Path, split: str, models: Optional[Path], threads: int) -> None:
    from .adapters.navsim_like.run import evaluate

    _setup(threads)
    _navsim_print(evaluate(out, split, models=(Path(models) / "models") if models else None))
    typer.echo(f"wrote {out}")


def _navsim_demo(out: Path, threads: int, overrides, config: Optional[Path] = None) -> None:
    from .adapters.navsim_like.run import demo

    _setup(threads)
    for res in demo(out, _navsim_preset(overrides, config)).values():
        _navsim_print(res)
    typer.echo(f"wrote {out / 'results.json'}")


@app.command("train-branch")
def train_branch_cmd(out: Path = OUT_OPT, benchmark: str = typer.Option("navsim_like", "--benchmark", "-b"),
                     branch: str = typer.Option(..., "--branch", help="fast | slow"),
                     epochs: Optional[int] = typer.Option(None, "--epochs", help="default: the preset's"),
                     head: Optional[str] = typer.Option(None, "--head", help="mlp | diffusion (default: the preset's)"),
                     threads: int = THREADS_OPT, overrides: Optional[list[str]] = OVERRIDES):
    """Imitation-train one branch of a one-shot benchmark on its training split (checkpoints, resumable)."""
    if benchmark != "navsim_like":
        _fail(f"train-branch supports navsim_like, got {benchmark!r}")
    if branch not in ("fast", "slow"):
        _fail(f"--branch must be fast or slow, got {branch!r}")
    if head not in (None, "mlp", "diffusion"):
        _fail(f"--head must be mlp or diffusion, got {head!r}")
    from .adapters.navsim_like.run import BATCH_SIZE, PRESETS, train_scenes
    from .adapters.navsim_like.store import SceneStore
    from .adapters.navsim_like.train_branch import train_branch

    _setup(threads)
    preset = PRESETS[_navsim_preset(overrides)]
    scenes = train_scenes(SceneStore(), preset)
    n = epochs or (preset.fast_epochs if branch == "fast" else preset.slow_epochs)
    stem = train_branch(branch, scenes, out / "models", epochs=n, head=head or preset.head, batch_size=BATCH_SIZE)
    typer.echo(f"wrote {stem}")


def main(argv: list[str] | None = None) -> None:
    """Console entry point. Errors print one clear line (set ASSCG_DEBUG=1 for the traceback)."""
    import os

    try:
        code = app(args=argv, prog_name="asscg", standalone_mode=False)
        if isinstance(code, int) and code:  # click returns the code of typer.Exit in this mode
            sys.exit(code)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except click.exceptions.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.exceptions.Abort:
        sys.exit(130)
    except Exception as exc:
        if os.environ.get("ASSCG_DEBUG"):
            raise
        typer.secho(f"error: {type(exc).__name__}: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(2 if isinstance(exc, (ConfigError, KeyError, ValueError, FileNotFoundError)) else 1)


def run(argv: list[str]) -> int:
    """Run the CLI in-process and return its exit status instead of raising ``SystemExit`` (scripts, tests)."""
    try:
        main(list(argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


if __name__ == "__main__":
    main()
