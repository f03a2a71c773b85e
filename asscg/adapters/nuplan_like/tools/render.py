"""Top-down video of one nuPlan-like episode (matplotlib Agg; no display needed).

Draws lanes (grey, route lanes darker), crosswalks, stop lines coloured by their light state, agents (vehicles
blue, parked grey, pedestrians orange), the ego (red) and the planned trajectory of each frame (red line), in
the usual y-up frame, following the ego. ``.gif`` is written with Pillow (always available with matplotlib);
``.mp4`` needs ffmpeg on PATH or the ``imageio-ffmpeg`` package.

Usage::

    from asscg.adapters.nuplan_like.tools.render import render_episode
    render_episode("waiting_for_pedestrian_to_cross", 3, "idm", "out.gif")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

LIGHT_COLORS = {"green": "#2ca02c", "yellow": "#ffbf00", "red": "#d62728"}


def _box(xy, heading, length, width):
    c, s = np.cos(heading), np.sin(heading)
    d, n = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    return np.array([xy + d + n, xy - d + n, xy - d - n, xy + d - n])


def run_episode(scenario_type: str, seed: int, planner: str = "idm", n_frames: int | None = None,
                cache_dir: str | None = None, options=None):
    """Run reference ``planner`` on scene (type, seed) through the core's frame step (the planner wrapped as a
    ``PlannerAdapter``, gate row ``never``), as ``asscg eval --planner`` runs it: the benchmark's scene (its
    accepted attempt) from its reset. Returns the benchmark's world, whose snapshots and plans are drawn.

    Args:
        n_frames: stop after this many frames (default: the whole episode).
        cache_dir: the benchmark's expert-rollout cache (default ``$ASSCG_CACHE``, or ``options.cache_dir``).
        options: the benchmark's ``NuplanLikeConfig`` (a run config's ``benchmark.options``; default: defaults).
    """
    # lazy: the world loads highway-env, and importing this module (``asscg nuplan-like render``) stays light
    from asscg.core.policies import make_policy
    from asscg.core.protocols import Scenario
    from asscg.core.stepper import EpisodeStepper, run_stepper

    from ..benchmark import NuplanLikeBenchmark
    from ..planners import PlannerAdapter, make_planner

    bench = NuplanLikeBenchmark(options, **({} if cache_dir is None else {"cache_dir": cache_dir}))
    if n_frames is not None:  # the stepper ends the episode after the benchmark's n_frames
        bench.n_frames = max(1, min(int(n_frames), bench.n_frames))
    adapter = PlannerAdapter(make_planner(planner), privileged_source=bench.privileged_state)
    scenario = Scenario(f"{scenario_type}/{seed}", scenario_type, int(seed), "render")
    stepper = EpisodeStepper(bench, adapter, scenario, policy_name="never").start()
    run_stepper(stepper, make_policy("never"))  # a cut-short episode scores as incomplete: not drawn, not an error
    if stepper.failure:
        raise RuntimeError(f"render: the episode of {scenario.scene_id} failed: {stepper.failure}")
    return bench.world


def draw_snapshot(ax, world, snap, view_m: float = 60.0, title: str | None = None) -> None:
    """Draw one recorded frame ``snap`` of ``world`` on ``ax``, centred on the ego, ``view_m`` [m] each side."""
    from matplotlib.patches import Polygon

    ax.clear()
    route = set(world.route_ids)
    kinds = world.agent_kind
    static = [type(v).__name__ == "StaticVehicle" for v in world.agents]
    cx, cy = snap.ego_center
    for g in world.lanes.values():
        n = np.array([-np.sin(g.heading), np.cos(g.heading)]).T * g.width / 2
        poly = np.concatenate([g.xy + n, (g.xy - n)[::-1]])
        ax.add_patch(Polygon(poly, closed=True, fc="#d9d9d9" if g.lane_id not in route else "#bdbdbd",
                             ec="#999999", lw=0.3, zorder=0))
    for cw in world.setup.crosswalks:
        ax.add_patch(Polygon(cw, closed=True, fc="none", ec="k", hatch="//", lw=0.5, zorder=1))
    for idx, s_line, light in world.setup.stop_lines:
        lane = world.road.network.get_lane(idx)
        p, h = lane.position(s_line, 0.0), lane.heading_at(s_line)
        n = np.array([-np.sin(h), np.cos(h)]) * lane.width_at(s_line) / 2
        ax.plot(*np.stack([p - n, p + n]).T, color=LIGHT_COLORS[snap.lights.get(light, "green")], lw=3, zorder=2)
    for m in range(len(world.agents)):
        xy = snap.agent_xy[m]
        if abs(xy[0] - cx) > view_m * 1.2 or abs(xy[1] - cy) > view_m * 1.2:
            continue
        color = "#ff7f0e" if kinds[m] == "pedestrian" else "#7f7f7f" if static[m] else "#1f77b4"
        ax.add_patch(Polygon(_box(xy, snap.agent_heading[m], world.agent_length[m], world.agent_width[m]),
                             closed=True, fc=color, ec="k", lw=0.4, zorder=3))
    p = world.ego.params
    ax.add_patch(Polygon(_box(snap.ego_center, snap.ego_heading, p.length, p.width), closed=True, fc="#d62728",
                         ec="k", lw=0.6, zorder=4))
    if snap.plan_xy is not None:
        ax.plot(snap.plan_xy[:, 0], snap.plan_xy[:, 1], color="#d62728", lw=1.0, zorder=5)
    ax.set_xlim(cx - view_m, cx + view_m)
    ax.set_ylim(cy - view_m, cy + view_m)
    ax.set_aspect("equal")
    ax.set_title(title if title is not None else f"{world.scene_id}  frame {snap.frame}  v={snap.ego_speed:.1f} m/s",
                 fontsize=8)


def render_world(world, out: str | Path, fps: int = 10, view_m: float = 60.0, every: int = 1) -> Path:
    """Write the recorded frames (0..end) of ``world`` to ``out`` (.gif or .mp4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    out = Path(out)
    snaps = world.episode_snapshots()[::every]
    fig, ax = plt.subplots(figsize=(6, 6), dpi=80)

    def draw(i):
        draw_snapshot(ax, world, snaps[i], view_m)
        ax.tick_params(labelsize=6)

    # plan_xy of a snapshot is the plan that led to it; shift so each frame shows the plan being followed
    anim = animation.FuncAnimation(fig, draw, frames=len(snaps), interval=1000 / fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".gif":
        anim.save(str(out), writer=animation.PillowWriter(fps=fps))
    elif out.suffix.lower() == ".mp4":
        if animation.FFMpegWriter.isAvailable():
            anim.save(str(out), writer=animation.FFMpegWriter(fps=fps))
        else:
            try:
                import imageio_ffmpeg

                matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
                anim.save(str(out), writer=animation.FFMpegWriter(fps=fps))
            except ImportError:
                plt.close(fig)
                raise RuntimeError("writing .mp4 needs ffmpeg on PATH or `pip install imageio-ffmpeg`; "
                                   "use a .gif output instead") from None
    else:
        plt.close(fig)
        raise ValueError(f"render: unsupported output {out.suffix!r}; use .gif or .mp4")
    plt.close(fig)
    return out


def render_episode(scenario_type: str, seed: int, planner: str, out: str | Path, n_frames: int | None = None,
                   fps: int = 10, every: int = 1, options=None) -> Path:
    """Run ``planner`` on scene (type, seed) and write its top-down video to ``out`` (``options``: the
    benchmark's ``NuplanLikeConfig``)."""
    world = run_episode(scenario_type, seed, planner, n_frames, options=options)
    return render_world(world, out, fps=fps, every=every)
