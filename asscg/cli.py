"""The ``asscg`` command line: thin wrappers that parse a config + overrides and call library functions.

The generic commands (``list collect train-sft train-rl eval demo compare verify serve-slow``) touch only the pipeline and work
for every suite alike: what runs is what the resolved config says. Every one takes ``--config FILE`` (default:
the benchmark's quick preset ``configs/<benchmark>/quick.yaml``), ``--out DIR`` and trailing ``key=value``
overrides (``rl.lambda_call=0.01 train.seeds=[0,1,2]``), and writes the resolved config into ``DIR/config.yaml``.

A suite may contribute its own tools as a sub-command group (``SuiteFactory.commands``), mounted under the
suite's name with dashes: ``asscg nuplan-like grid``, ``asscg navsim-like train-branch``.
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
FORCE_OPT = typer.Option(False, "--force", help="recompute stages of OUT made with another configuration")
OVERRIDES = typer.Argument(None, help="key=value config overrides")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


_REPO = Path(__file__).resolve().parents[1]


def _default_config(benchmark: str | None) -> Path | None:
    """``configs/<benchmark>/quick.yaml`` of the working directory, else of the repository asscg came from."""
    if benchmark is None:
        return None
    for root in (Path("."), _REPO):
        path = root / "configs" / benchmark / "quick.yaml"
        if path.is_file():
            return path
    return None


def _pipeline_config(config: Optional[Path], benchmark: Optional[str], executor: Optional[str],
                     overrides: Optional[list[str]], extra: Optional[list[str]] = None, out: Optional[Path] = None,
                     models: Optional[Path] = None):
    """The resolved config: ``--config`` (else the run's own ``OUT/config.yaml``, so seeds and every other
    setting travel from one stage's command to the next; else, for ``eval --models RUN``, the config ``RUN``'s
    gates were trained with, without its ``eval`` section, so that the command's own evaluation settings apply;
    else the benchmark's quick preset) <- overrides."""
    from .core.config import read_yaml
    from .core.pipeline import PipelineConfig

    overrides = list(overrides or []) + list(extra or [])
    if benchmark:
        overrides.insert(0, f"benchmark.name={benchmark}")
    if executor:
        overrides.append(f"executor={executor}")
    recorded = None if out is None else Path(out) / "config.yaml"
    trained = None if models is None else Path(models) / "config.yaml"
    try:
        if config is None and recorded is not None and recorded.is_file():
            path = recorded
        elif config is None and trained is not None and trained.is_file():
            base = {k: v for k, v in read_yaml(trained).items() if k != "eval"}
            return load_config(PipelineConfig, None, overrides, base=base)
        else:
            path = config or _default_config(benchmark)
        return load_config(PipelineConfig, path, overrides)
    except ConfigError as exc:
        _fail(str(exc))


def _setup(threads: int) -> None:
    import torch

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    torch.set_num_threads(max(1, threads))


def _run(cfg, out: Path, force: bool = False):
    from .core.pipeline import Run

    try:
        return Run(cfg, out, force=force)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))


@app.command("list")
def list_cmd(kind: str = typer.Argument("all", help="benchmarks | adapters | policies | backbones | all")):
    """List registered plug-ins."""
    from .core.backbones import BACKBONES
    from .core.registry import ADAPTERS, BENCHMARKS, POLICIES

    # a stride row is spelt with its stride (every_5); the registry's "every_k" is the class behind it
    policies = [("every_K (e.g. every_5)" if p == "every_k" else p) for p in POLICIES.names()]
    tables = {"benchmarks": BENCHMARKS.names(), "adapters": ADAPTERS.names(), "policies": policies,
              "backbones": sorted(BACKBONES)}
    if kind != "all" and kind not in tables:
        _fail(f"unknown kind {kind!r}; choose from {', '.join(tables)} or all")
    for name, entries in tables.items():
        if kind in ("all", name):
            typer.echo(f"{name}: {', '.join(entries) or '(none)'}")


@app.command()
def collect(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
            executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT, force: bool = FORCE_OPT,
            overrides: Optional[list[str]] = OVERRIDES):
    """Roll every training scene out under each fixed stride and Never (the SFT label source); resumable."""
    from .core.pipeline import collect_schedules

    cfg = _pipeline_config(config, benchmark, executor, overrides, out=out)
    _setup(threads)
    run = _run(cfg, out, force)
    try:
        episodes = collect_schedules(run)
    finally:
        run.close()
    typer.echo(f"{len(episodes)} schedule episodes in {out / 'logs' / 'schedules'}")


@app.command("train-sft")
def train_sft_cmd(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
                  executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT, force: bool = FORCE_OPT,
                  overrides: Optional[list[str]] = OVERRIDES):
    """SFT of one gate per training seed on the best fixed schedule of each scene (collects it if missing)."""
    from .core.pipeline import train_sft_stages

    cfg = _pipeline_config(config, benchmark, executor, overrides, out=out)
    _setup(threads)
    run = _run(cfg, out, force)
    try:
        for seed, stem in train_sft_stages(run, cfg.train.seeds).items():  # collects the schedules if needed
            typer.echo(f"sft seed {seed}: {stem}")
    finally:
        run.close()


@app.command("train-rl")
def train_rl_cmd(out: Path = OUT_OPT, config: Optional[Path] = CONFIG_OPT, benchmark: Optional[str] = BENCH_OPT,
                 executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT, force: bool = FORCE_OPT,
                 overrides: Optional[list[str]] = OVERRIDES):
    """Rounds of behaviour rollouts + offline RL from the SFT gates, for each of ``train.algos`` (grpo, ppo), and
    from untrained gates for each of ``train.rl_only``."""
    from .core.pipeline import train_rl_stages, train_sft_stages

    cfg = _pipeline_config(config, benchmark, executor, overrides, out=out)
    _setup(threads)
    run = _run(cfg, out, force)
    try:
        train_sft_stages(run, cfg.train.seeds)  # a gate of another SFT configuration is refused, not trained on
        for (a, seed), final in train_rl_stages(run, cfg.train.algos, cfg.train.seeds).items():
            typer.echo(f"{a} seed {seed}: {final}")
        if cfg.train.rl_only:
            for (a, seed), final in train_rl_stages(run, cfg.train.rl_only, cfg.train.seeds, base="init").items():
                typer.echo(f"{a} (RL only) seed {seed}: {final}")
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
    cfg = _pipeline_config(config, benchmark, executor, overrides, extra, out=out, models=models)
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
def demo(out: Path = OUT_OPT, benchmark: Optional[str] = BENCH_OPT, config: Optional[Path] = CONFIG_OPT,
         executor: Optional[str] = EXEC_OPT, threads: int = THREADS_OPT, force: bool = FORCE_OPT,
         overrides: Optional[list[str]] = OVERRIDES):
    """The full pipeline on a benchmark's quick preset: (prepare ->) schedules -> SFT -> RL -> eval."""
    from .core.pipeline import run_pipeline
    from .core.report import markdown_table, plot_score_vs_compute, print_results

    default = None if config or (out / "config.yaml").is_file() else "synthetic"  # the README's quick demo
    cfg = _pipeline_config(config, benchmark or default, executor, overrides, out=out)
    _setup(threads)
    try:
        results = run_pipeline(cfg, out, force=force)
    except (KeyError, ValueError) as exc:
        _fail(str(exc))
    print_results(results, per_type=True)
    plot_score_vs_compute(results, out / "score_vs_compute.png")
    (out / "results.md").write_text(markdown_table(results) + "\n")
    typer.echo(f"wrote {out / 'results.json'}")


@app.command()
def compare(results: list[Path] = typer.Argument(..., help="results.json files, then key=value overrides"),
            out: Path = OUT_OPT,
            rows: Optional[str] = typer.Option(None, "--rows", help="comma-separated row names to keep"),
            config: Optional[Path] = typer.Option(None, "--config", "-c",
                                                  help="YAML of compare settings (rows, label, plot)")):
    """Put the rows of several results files (same benchmark and split) into one table and one plot.

    Trailing ``key=value`` arguments override the settings of ``asscg.core.compare.CompareConfig``
    (``rows=[always,sft_grpo] label=none plot=false``)."""
    from .core.compare import CompareConfig, merge_results
    from .core.io import atomic_write_json, atomic_write_text
    from .core.report import markdown_table, plot_score_vs_compute, print_results

    files = [p for p in results if "=" not in str(p)]
    overrides = [str(p) for p in results if "=" in str(p)]
    if rows is not None:
        overrides.append(f"rows=[{rows}]")
    try:
        cfg = load_config(CompareConfig, config, overrides)
        merged = merge_results(files, cfg)
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "compare.json", merged)
    atomic_write_text(out / "compare.md", markdown_table(merged) + "\n")
    if cfg.plot:
        plot_score_vs_compute(merged, out / "score_vs_compute.png")
    print_results(merged)


@app.command()
def verify(paths: list[Path] = typer.Argument(..., help="rollout log directories, or run directories (OUT/logs/*)"),
           repair: bool = typer.Option(False, "--repair", help="drop damaged shards from their manifests")):
    """Check every shard of rollout logs against its manifest (sha256, rows, ids); ``--repair`` drops the damaged
    ones, so that rerunning the command that wrote a log collects exactly their episodes again."""
    from .core.data import MANIFEST, DataError, repair_log, verify_log

    logs: list[Path] = []
    for path in paths:
        if (path / MANIFEST).is_file():
            logs.append(path)
        elif (path / "logs").is_dir():
            logs += sorted(p for p in (path / "logs").iterdir() if (p / MANIFEST).is_file())
        else:
            _fail(f"{path}: neither a rollout log (no {MANIFEST}) nor a run directory (no logs/)")
    n_bad = 0
    for log_dir in logs:
        try:
            if repair:
                for message in repair_log(log_dir):
                    typer.echo(f"repaired {log_dir}: {message}")
            rep = verify_log(log_dir)
        except DataError as exc:
            n_bad += 1
            typer.secho(f"BAD {exc}", fg=typer.colors.RED, err=True)
            continue
        extra = "".join(f"; {what}: {', '.join(names)}" for what, names in
                        (("unlisted shards (ignored)", rep.unlisted), ("orphan temp files", rep.orphan_tmp)) if names)
        typer.echo(f"ok  {log_dir}: {rep.n_shards} shards, {rep.n_episodes} episodes, {rep.n_rows} rows{extra}")
    if n_bad:
        raise typer.Exit(1)


@app.command("serve-slow")
def serve_slow_cmd(model: Optional[Path] = typer.Option(None, "--model", "-m",
                                                        help="causal-LM checkpoint directory; default: a suite's "
                                                             "built-in one (nuplan_like: the driving LM)"),
                   port: int = typer.Option(8000, "--port", "-p", help="TCP port"),
                   host: str = typer.Option("127.0.0.1", "--host", help="address to listen on"),
                   name: Optional[str] = typer.Option(None, "--name", help="model id served (default: the folder name)"),
                   benchmark: Optional[str] = typer.Option(
                       None, "--benchmark", "-b", help="without --model: serve this suite's built-in slow model "
                                                       "(default: the one registered suite that declares one)"),
                   threads: int = THREADS_OPT):
    """Serve a slow planner's language model as an OpenAI-compatible /v1/chat/completions endpoint (extra llm)."""
    try:
        from .llm.server import serve
    except ImportError as exc:
        _fail(f"serve-slow needs the llm extra (pip install 'asscg[llm]'): {exc}")
    if model is None:
        from .core.protocols import ContractError
        from .core.suite import builtin_slow_model

        try:
            model, builtin_name = builtin_slow_model(benchmark)
        except (ContractError, KeyError) as exc:
            _fail(f"serve-slow: {exc}")
        name = name or builtin_name
    try:
        serve(model, host=host, port=port, threads=threads, model_name=name)
    except ImportError as exc:
        _fail(f"serve-slow needs the llm extra (pip install 'asscg[llm]'): {exc}")


def _mount_suite_commands() -> None:
    """Mount each registered suite's own command group under its name (``nuplan_like`` -> ``nuplan-like``)."""
    from .core.registry import BENCHMARKS
    from .core.suite import SuiteFactory

    for name, entry in BENCHMARKS.registered().items():
        if isinstance(entry, SuiteFactory) and entry.commands is not None:
            app.add_typer(entry.commands(), name=name.replace("_", "-"),
                          help=f"{name}'s own tools. {entry.summary}")


_mount_suite_commands()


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
