"""``asscg navsim-like ...``: the suite's own tools (the generic ``asscg demo/eval/... -b navsim_like`` run the
pipeline). Both read the typed options like the generic commands: ``--config FILE`` (default
``configs/navsim_like/quick.yaml``) and trailing ``benchmark.options.<key>=value`` overrides.

    asscg navsim-like train-branch --branch fast --out runs/nv [--epochs N] [--head mlp|diffusion]
    asscg navsim-like render --scene changing_lane/32001/30 --out cam.png [--branches runs/nv/branches]
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .options import BRANCHES, HEADS

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="navsim_like tools: train one branch, render a scene.")

CONFIG_OPT = typer.Option(None, "--config", "-c", help="YAML config; default configs/navsim_like/quick.yaml")
OVERRIDES = typer.Argument(None, help="key=value config overrides (benchmark.options.<key>=...)")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


def _options(config: Optional[Path], overrides: Optional[list[str]]):
    """The suite's typed options from the config file and overrides (strict: a bad key fails naming it)."""
    from asscg.cli import _pipeline_config
    from asscg.core.config import ConfigError
    from asscg.core.suite import suite_factory

    cfg = _pipeline_config(config, "navsim_like", None, overrides)
    try:
        return suite_factory("navsim_like").load_options(cfg.benchmark.options)
    except ConfigError as exc:
        _fail(str(exc))


@app.command("train-branch")
def train_branch_cmd(branch: str = typer.Option(..., "--branch", help="fast | slow"),
                     out: Path = typer.Option(..., "--out", "-o",
                                              help="run directory: the branch goes to OUT/branches (or "
                                                   "benchmark.options.branches_dir), where a demo finds it"),
                     config: Optional[Path] = CONFIG_OPT,
                     epochs: Optional[int] = typer.Option(None, "--epochs", help="default: the options' epochs"),
                     head: Optional[str] = typer.Option(None, "--head", help="mlp | diffusion (default: the options')"),
                     threads: int = typer.Option(1, "--threads", help="torch threads"),
                     overrides: Optional[list[str]] = OVERRIDES):
    """Imitation-train one branch on navtrain (generated if missing); resumable, a finished branch is kept."""
    if branch not in BRANCHES:
        _fail(f"--branch must be fast or slow, got {branch!r}")
    if head is not None and head not in HEADS:
        _fail(f"--head must be mlp or diffusion, got {head!r}")
    if epochs is not None and epochs < 1:
        _fail(f"--epochs must be >= 1, got {epochs}")
    o = _options(config, overrides)
    import torch

    from .suite import branches_dir, store_of, train_branches

    torch.set_num_threads(max(1, threads))
    try:
        stems = train_branches(o, store_of(o), branches_dir(o, out), (branch,),
                               epochs=None if epochs is None else {branch: epochs}, head=head)
    except (KeyError, ValueError, RuntimeError) as exc:
        _fail(str(exc))
    typer.echo(f"wrote {stems[branch]}")


@app.command()
def render(scene: str = typer.Option(..., "--scene", help="scene id TYPE/SEED/T0, e.g. changing_lane/32001/30"),
           out: Path = typer.Option(..., "--out", "-o", help="output image (.png)"),
           branches: Optional[Path] = typer.Option(None, "--branches",
                                                   help="folder with the trained fast and slow branches (e.g. "
                                                        "RUN/branches): adds their trajectories"),
           config: Optional[Path] = CONFIG_OPT, overrides: Optional[list[str]] = OVERRIDES):
    """The front camera beside a top-down view: expert (green), PDM-Closed (yellow), fast (blue), slow (red)."""
    if branches is not None and not (branches / "fast.json").is_file():
        _fail(f"--branches {branches}: no trained fast branch there (fast.json)")
    o = _options(config, overrides)
    from .render import render_scene
    from .suite import store_of

    try:
        path = render_scene(scene, out, models=branches, store=store_of(o))
    except (KeyError, ValueError, RuntimeError) as exc:
        _fail(str(exc).strip("'\""))
    typer.echo(f"wrote {path}")
