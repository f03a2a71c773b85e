"""``asscg nuplan-like ...``: the suite's own tools (mounted by the generic CLI from ``SuiteFactory.commands``).

``grid`` (every scene under every fixed schedule), ``intervals`` (equivalent / effective / failure intervals by
re-simulation) and ``render`` (a top-down video of one episode). This module stays light: each command imports
what it needs when it runs.

Like the generic commands, each takes ``--config FILE`` (default ``configs/nuplan_like/quick.yaml``) and trailing
``key=value`` overrides, loaded strictly into the pipeline config (an unknown key fails naming it). What each
tool reads from it: ``benchmark.options`` (all three), ``benchmark.adapter`` / ``benchmark.adapter_options``
(grid, intervals), ``runtime`` (grid; intervals its ``max_reuse_age``), ``executor`` and ``workers`` (grid,
intervals; the ``--executor`` / ``--workers`` flags win).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(no_args_is_help=True, add_completion=False, help="nuplan_like tools: grid, intervals, render.")

THREADS_OPT = typer.Option(1, "--threads", help="torch threads in this process (workers always use 1)")
CONFIG_OPT = typer.Option(None, "--config", "-c", help="YAML config; default configs/nuplan_like/quick.yaml")
OVERRIDES = typer.Argument(None, help="key=value config overrides, e.g. benchmark.options.max_attempts=4")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _setup(threads: int) -> None:
    import logging

    import torch

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    torch.set_num_threads(max(1, threads))


def _config(config: Optional[Path], overrides: Optional[list[str]]):
    """The resolved pipeline config of a tool: ``--config`` (default: the quick preset) <- overrides; the suite's
    options are checked strictly too. Returns (config, typed benchmark options)."""
    from asscg.cli import _default_config
    from asscg.core.config import ConfigError, load_config
    from asscg.core.pipeline import PipelineConfig

    from .suite import NUPLAN_LIKE

    try:
        cfg = load_config(PipelineConfig, config or _default_config("nuplan_like"), list(overrides or []))
        if cfg.benchmark.name != "nuplan_like":
            raise ConfigError(f"benchmark.name is {cfg.benchmark.name!r}; the nuplan-like tools run nuplan_like")
        return cfg, NUPLAN_LIKE.load_options(cfg.benchmark.options)
    except ConfigError as exc:
        _fail(str(exc))


def _scene_arg(item: str):
    from asscg.core.protocols import Scenario

    if "/" not in item:
        _fail(f"--scene must be TYPE/SEED, got {item!r}")
    stype, seed = item.rsplit("/", 1)
    try:
        return Scenario(item, stype, int(seed))
    except ValueError:
        _fail(f"--scene seed must be an integer, got {seed!r}")


def _split_scenes(split: str, max_per_type: Optional[int], options=None):
    from .fastslow.training import split_scenes

    try:
        return split_scenes(split, max_per_type, options)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))


@app.command()
def render(out: Path = typer.Option(..., "--out", "-o", help="output video (.gif, or .mp4 with ffmpeg)"),
           scene: str = typer.Option(..., "--scene", help="scene id TYPE/SEED, e.g. changing_lane/3"),
           planner: str = typer.Option("idm", "--planner", help="reference planner"),
           frames: Optional[int] = typer.Option(None, "--frames", help="render only the first N frames"),
           config: Optional[Path] = CONFIG_OPT, overrides: Optional[list[str]] = OVERRIDES):
    """Top-down video of one episode of a reference planner (reads ``benchmark.options`` of the config)."""
    from .tools.render import render_episode

    _, options = _config(config, overrides)
    sc = _scene_arg(scene)
    typer.echo(f"wrote {render_episode(sc.scenario_type, sc.seed, planner, out, n_frames=frames, options=options)}")


@app.command()
def grid(out: Path = typer.Option(..., "--out", "-o", help="output directory"),
         split: str = typer.Option("hard20", "--split", help="split name, manifest path or seeds:N"),
         max_per_type: Optional[int] = typer.Option(None, "--max-per-type", help="first N scenes per type"),
         executor: Optional[str] = typer.Option(None, "--executor", help="local | ray | serial (default: config)"),
         workers: Optional[int] = typer.Option(None, "--workers", help="executor workers (default: config, else 1)"),
         schedules: Optional[str] = typer.Option(None, "--schedules",
                                                 help="comma-separated rows (default: all nine), e.g. never,every_1"),
         weights: Optional[Path] = typer.Option(None, "--weights",
                                                help="fast-planner checkpoint stem (default: the committed weights)"),
         threads: int = THREADS_OPT, config: Optional[Path] = CONFIG_OPT,
         overrides: Optional[list[str]] = OVERRIDES):
    """Fixed-schedule grid: every scene under every_K (K in 1,3,5,10,20,50,100), never, first_then_cache (resumes)."""
    from asscg.core.config import ConfigError
    from asscg.core.pipeline import runtime_changes

    from .tools.grid import SCHEDULES, print_summary, run_grid

    cfg, options = _config(config, overrides)
    _setup(threads)
    rows = tuple(s.strip() for s in schedules.split(",") if s.strip()) if schedules else SCHEDULES
    unknown = [s for s in rows if s not in SCHEDULES]
    if unknown or not rows:
        _fail(f"--schedules: {unknown or schedules!r} not among {', '.join(SCHEDULES)}")
    if weights is not None and not weights.with_suffix(".json").is_file():
        _fail(f"--weights {weights}: no checkpoint {weights.with_suffix('.json')} (give the stem, without suffix)")
    b = cfg.benchmark
    adapter_options = {**b.adapter_options, **({"weights": str(weights)} if weights else {})}
    try:
        summary = run_grid(_split_scenes(split, max_per_type, options), out, executor=executor or cfg.executor,
                           workers=workers or cfg.workers or 1, schedules=rows, suite_options=dict(b.options),
                           adapter=b.adapter, runtime=runtime_changes(cfg.runtime),
                           adapter_options=adapter_options or None)
    except (ConfigError, KeyError, ValueError) as exc:
        _fail(str(exc))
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
              executor: Optional[str] = typer.Option(None, "--executor", help="serial | local | ray (default: config)"),
              workers: Optional[int] = typer.Option(None, "--workers",
                                                    help="parallel scenes (default: config, else 1)"),
              timelines: bool = typer.Option(True, "--timelines/--no-timelines", help="draw one PNG per scene"),
              prune: bool = typer.Option(False, "--prune/--no-prune",
                                         help="skip rollouts that cannot be failures (their delta is NaN)"),
              reuse: Optional[Path] = typer.Option(None, "--reuse",
                                                   help="earlier --out whose deltas to take over (coarser --every)"),
              threads: int = THREADS_OPT, config: Optional[Path] = CONFIG_OPT,
              overrides: Optional[list[str]] = OVERRIDES):
    """Equivalent / effective / failure intervals of episodes (paper 3.2); prints them and draws timelines.

    Scenes are analysed through the executor and each is saved to OUT/scenes/ when done, so a rerun resumes;
    ``--reuse`` refines an earlier run's candidate grid at the cost of the new candidates only."""
    from .tools.intervals import IntervalConfig, analyse_scenes, draw_timeline, format_intervals, save

    run_cfg, options = _config(config, overrides)
    _setup(threads)
    scenes = [_scene_arg(item) for item in scene or []]
    if split:
        scenes += _split_scenes(split, max_per_type, options)
    if not scenes:
        _fail("give --scene TYPE/SEED or --split NAME")
    b = run_cfg.benchmark
    suite = ({"options": dict(b.options), "adapter": b.adapter, "adapter_options": dict(b.adapter_options)}
             if b.options or b.adapter or b.adapter_options else None)
    try:
        cfg = IntervalConfig(base=base, tau_sim=tau_sim, tau_perf=tau_perf, every=every, prune=prune,
                             max_reuse_age=run_cfg.runtime.max_reuse_age)
        results = analyse_scenes(scenes, out, cfg, executor=executor or run_cfg.executor,
                                 workers=workers or run_cfg.workers or 1, reuse=reuse, suite=suite)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))
    for res in results:
        typer.echo(format_intervals(res))
        if timelines:
            png = draw_timeline(res, out / f"{res.scene_id.replace('/', '_')}_timeline.png")
            typer.echo(f"  timeline: {png}")
    stats = save(results, out, tau_perf)
    typer.echo(f"{stats['scenes_with_failure']}/{stats['n_scenes']} scenes with a failure interval "
               f"({100 * stats['fraction_with_failure']:.0f} %); wrote {out / 'intervals.json'}")


@app.command()
def qualitative(run_dir: Path = typer.Argument(..., help="a run folder (its config.yaml and models/)"),
                scene: list[str] = typer.Option(..., "--scene", help="TYPE/SEED (repeatable; the paper shows 2)"),
                out: Path = typer.Option(..., "--out", "-o", help="output PNG"),
                row: str = typer.Option("sft_grpo", "--row", help="learned row whose gate is drawn"),
                train_seed: int = typer.Option(0, "--train-seed", help="training seed of the gate"),
                steps: str = typer.Option("0,10,30,50,70,90,100", "--steps", help="snapshot frames"),
                threads: int = THREADS_OPT):
    """The qualitative figure: top-down snapshots under always-Query and the gate, each with its action timeline."""
    from .tools.qualitative import qualitative_figure

    _setup(threads)
    try:
        frames = [int(s) for s in steps.split(",") if s.strip()]
    except ValueError:
        _fail(f"--steps must be comma-separated integers, got {steps!r}")
    try:
        summary = qualitative_figure(run_dir, [_scene_arg(s) for s in scene], out, row=row, train_seed=train_seed,
                                     steps=frames)
    except (FileNotFoundError, ValueError, RuntimeError) as exc:
        _fail(str(exc))
    for name, v in summary.items():
        typer.echo(f"{name}: {v['score']:.2f}  {v['actions']}")
    typer.echo(f"wrote {out}")
