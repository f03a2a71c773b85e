"""The paper's qualitative figure: scenes under always-Query and under a learned gate, side by side.

For each scene, one row of top-down snapshots per policy at the chosen steps (the paper: 0, 10, 30, 50, 70, 90,
100) and under it the policy's action timeline (Query / Cache / Drop per frame, the snapshot steps marked).
The episodes are run again from the run folder's own config and gate checkpoint -- they are deterministic, so
they are the evaluation's episodes -- and drawn from the world's recorded states.

    asscg nuplan-like qualitative RUN_DIR --scene traversing_pickup_dropoff/20007 --scene stopping_with_lead/20003 \\
        --row sft_grpo --train-seed 0 --out docs/figures/nuplan_qualitative.png
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from asscg.core.protocols import Scenario

PAPER_STEPS = (0, 10, 30, 50, 70, 90, 100)
ACTION_COLORS = {"QUERY": "#d62728", "CACHE": "#1f77b4", "DROP": "#bdbdbd"}


def _episode_and_world(cfg, scenario: Scenario, policy):
    """Run one episode of ``policy`` (a PolicySpec) on ``scenario`` with the run's suite and adapter."""
    from asscg.core.pipeline import runtime_changes
    from asscg.core.suite import resolved_options
    from asscg.core.tasks import EpisodeTask, SuiteRef, run_task_here

    b = cfg.benchmark
    ref = SuiteRef(b.name, resolved_options(b.name, b.options), b.adapter, dict(b.adapter_options))
    ep, suite = run_task_here(EpisodeTask(ref, policy, scenario, 0, 0, runtime_changes(cfg.runtime)))
    if ep.failed:
        raise RuntimeError(f"qualitative: the {policy.name} episode of {scenario.scene_id} failed: {ep.result.reason}")
    return ep, suite.benchmark.world, list(suite.space.members)


def qualitative_figure(run_dir: str | Path, scenes: Sequence[Scenario], out: str | Path, *, row: str = "sft_grpo",
                       train_seed: int = 0, steps: Sequence[int] = PAPER_STEPS, view_m: float = 30.0) -> dict:
    """Draw ``scenes`` under always-Query and under the run's learned ``row`` (checkpoint
    ``RUN/models/<row>_seed<train_seed>``) into the PNG ``out``; returns each episode's score and action counts.

    Raises:
        FileNotFoundError: the run folder has no ``config.yaml`` or no such checkpoint (both named).
        ValueError: a step beyond the episode's last frame.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from asscg.core.config import load_config
    from asscg.core.pipeline import PipelineConfig
    from asscg.core.tasks import PolicySpec

    from .render import draw_snapshot

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise FileNotFoundError(f"{run_dir / 'config.yaml'}: not a run folder (no config.yaml)")
    cfg = load_config(PipelineConfig, run_dir / "config.yaml")
    stem = run_dir / "models" / f"{row}_seed{train_seed}"
    if not stem.with_suffix(".json").is_file():
        raise FileNotFoundError(f"{stem}.json: no checkpoint of row {row!r}, training seed {train_seed}")
    policies = [("always", PolicySpec("fixed", "always")),
                (row, PolicySpec("learned", row, checkpoint=str(stem), allowed_actions=cfg.train.allowed_actions))]
    steps = [int(s) for s in steps]
    n_rows = len(scenes) * len(policies)
    fig = plt.figure(figsize=(1.9 * len(steps), 1.45 * n_rows), dpi=130)
    grid = fig.add_gridspec(2 * n_rows, len(steps), height_ratios=[1.0, 0.16] * n_rows, hspace=0.8, wspace=0.05)
    summary: dict = {}
    for i, sc in enumerate(scenes):
        for j, (name, spec) in enumerate(policies):
            ep, world, names = _episode_and_world(cfg, sc, spec)
            snaps = {s.frame: s for s in world.episode_snapshots()}
            late = [s for s in steps if s not in snaps]
            if late:
                raise ValueError(f"qualitative: steps {late} lie beyond the last frame {max(snaps)} of {sc.scene_id}")
            r = 2 * (i * len(policies) + j)
            for k, step in enumerate(steps):
                ax = fig.add_subplot(grid[r, k])
                draw_snapshot(ax, world, snaps[step], view_m, title=f"t={step}")
                cy = snaps[step].ego_center[1]  # the roads run along x: a wide strip shows more of them
                ax.set_ylim(cy - 0.4 * view_m, cy + 0.4 * view_m)
                ax.set_xticks([])
                ax.set_yticks([])
                if k == 0:
                    ax.set_ylabel(f"{sc.scene_id.replace('/', chr(10))}\n{name}: {ep.score:.1f}", fontsize=6)
            acts = [names[f.action] for f in ep.frames]
            tl = fig.add_subplot(grid[r + 1, :])
            tl.bar(np.arange(len(acts)), 1.0, width=1.0, color=[ACTION_COLORS.get(a, "k") for a in acts])
            for step in steps:
                tl.axvline(step, color="k", lw=0.6)
            tl.set_xlim(-0.5, len(acts) - 0.5)
            tl.set_yticks([])
            tl.tick_params(labelsize=6)
            counts = {a: acts.count(a) for a in names}
            summary[f"{sc.scene_id}/{name}"] = {"score": ep.score, "actions": counts}
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in ACTION_COLORS.values()]
    fig.legend(handles, list(ACTION_COLORS), loc="lower center", ncol=3, fontsize=7, frameon=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return summary
