"""Episode files: one closed-loop episode's per-frame states as Parquet (``DIR/episodes/*.parquet``).

The schema (version :data:`SCHEMA_VERSION`) is documented in ``docs/nuplan_like.md``; in short, one row per
recorded frame (the 2 s warm-up history, frames -20..-1, then the episode's frames 0..150), with

- ``frame`` (int32), ``time_s`` (float64, ``0.1 * frame``: 0 at the first planner decision), ``scored`` (bool:
  the states the planner was called at, frames 0..149 of a done episode, the history the metrics read; frame
  150, the state after the last decision, is recorded but not scored, as in the devkit);
- the ego: ``ego_rear_axle_{x,y}``, ``ego_center_{x,y}``, ``ego_heading``, ``ego_velocity_{x,y}`` and
  ``ego_acceleration_{x,y}`` (world-frame vectors of the box centre; the acceleration as the devkit's bicycle
  gives it, (a + r (omega^2 + alpha)) along the heading: what the metrics read), ``ego_yaw_rate``,
  ``ego_speed``, ``ego_steering``, ``ego_length``, ``ego_width``, ``ego_rear_axle_to_center``;
- the map context: ``ego_lane_id``, ``ego_on_route``, ``route_lane_ids`` (list<string>), ``speed_limit_mps``
  (the ego lane's limit), ``traffic_lights`` (list<struct<light_id, state>>);
- ``agents``: list<struct<id, class, x, y, heading, vx, vy, length, width>>, every track of the scene;
- ``plan_x`` / ``plan_y``: the planner trajectory tracked during the frame that ended at this row (null for the
  first row);
- the running metric values ``metric_{ttc,lim,comf,coll,drivable,direct,prog}`` (value over the scored frames
  0..t, so frame 150 repeats frame 149's, the final value; null for warm-up rows and for failed episodes); the
  final score and components are in the metadata, with ``metric_version`` (the scoring conventions).

Episode-level facts are JSON in the Parquet schema metadata under the key ``b"asscg"`` (see :func:`read_episode`).
All positions [m], headings [rad] counter-clockwise from +x, velocities [m/s], accelerations [m/s^2], one world
frame per scene. :func:`~asscg.adapters.nuplan_like.tools.episodes.rescore_episode` rebuilds the scene's map from
(type, seed, attempt) and re-scores a file with the metrics, which must reproduce the stored score.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from asscg.core.io import atomic_write

from .metrics import METRIC_VERSION, expert_route_lane_ids, score_states
from .world.scenarios import GENERATOR_VERSION
from .world.states import AgentStates, EgoStates, EpisodeStates

SCHEMA_VERSION = 2  # 1: every frame >= 0 scored (151 states), acceleration a d + v omega n (METRIC_VERSION nm-1)
META_KEY = b"asscg"
METRIC_COLUMNS = ("ttc", "lim", "comf", "coll", "drivable", "direct", "prog")


def episode_filename(episode_id: str) -> str:
    """``changing_lane/20003/idm/0`` -> ``changing_lane__20003__idm__0.parquet`` (safe on every file system)."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", str(episode_id).replace("/", "__")) + ".parquet"


def _schema():
    import pyarrow as pa  # lazy (here and below): only writing or reading a file needs pyarrow

    f64, s = pa.float64(), pa.string()
    agent = pa.struct([("id", s), ("class", s), ("x", f64), ("y", f64), ("heading", f64), ("vx", f64),
                       ("vy", f64), ("length", f64), ("width", f64)])
    light = pa.struct([("light_id", s), ("state", s)])
    fields = [("frame", pa.int32()), ("time_s", f64), ("scored", pa.bool_())]
    fields += [(f"ego_{k}", f64) for k in ("rear_axle_x", "rear_axle_y", "center_x", "center_y", "heading",
                                           "velocity_x", "velocity_y", "acceleration_x", "acceleration_y",
                                           "yaw_rate", "speed", "steering", "length", "width",
                                           "rear_axle_to_center")]
    fields += [("ego_lane_id", s), ("ego_on_route", pa.bool_()), ("route_lane_ids", pa.list_(s)),
               ("speed_limit_mps", f64), ("traffic_lights", pa.list_(light)), ("agents", pa.list_(agent)),
               ("plan_x", pa.list_(f64)), ("plan_y", pa.list_(f64))]
    fields += [(f"metric_{k}", f64) for k in METRIC_COLUMNS]
    return pa.schema(fields)


def _record_field(record: Any, name: str, default: Any = None) -> Any:
    if record is None:
        return default
    if isinstance(record, dict):
        return record.get(name, default)
    return getattr(record, name, default)


def episode_table(benchmark: Any, episode_record: Any = None):
    """The :mod:`pyarrow` table (with metadata) of the episode the benchmark's world holds."""
    import pyarrow as pa

    world = getattr(benchmark, "world", None)
    scenario = getattr(benchmark, "scenario", None)
    rec_scene = _record_field(episode_record, "scene_id", None)
    if world is None or (rec_scene is not None and rec_scene != world.scene_id):
        return _empty_table(episode_record, "the benchmark holds no world of this scene (reset failed?)"
                            if world is not None else "the benchmark holds no world (reset failed?)")
    snaps = world.snapshots
    n = len(snaps)
    p = world.ego.params
    route = list(world.route_ids)
    route_set = set(route)

    # Running metrics over the scored frames: recomputed from the recorded states (the same pure functions the
    # benchmark's score() calls), so the file is self-consistent whatever the record holds.
    metrics: dict[str, np.ndarray] = {}
    final: dict[str, Any] = {}
    if world.done:
        rec = benchmark.expert_record(scenario)
        lane_map = world.lane_map()
        scored = score_states(world.history_states(), lane_map, rec.ego)
        metrics = {k: scored.per_frame[k] for k in METRIC_COLUMNS}
        final = {"score": scored.score, "components": dict(scored.components), "expert_attempt": int(rec.attempt),
                 "expert_route_lane_ids": list(expert_route_lane_ids(lane_map, rec.ego))}

    cols: dict[str, list] = {name: [] for name in _schema().names}
    n_agents = len(world.agents)
    history = {s.frame for s in world.history_snapshots()}
    for snap in snaps:
        cols["frame"].append(int(snap.frame))
        cols["time_s"].append(float(snap.frame) * 0.1)
        cols["scored"].append(snap.frame in history)
        acc = snap.ego_acc_devkit
        vals = {"rear_axle_x": snap.ego_rear[0], "rear_axle_y": snap.ego_rear[1], "center_x": snap.ego_center[0],
                "center_y": snap.ego_center[1], "heading": snap.ego_heading, "velocity_x": snap.ego_vel[0],
                "velocity_y": snap.ego_vel[1], "acceleration_x": acc[0], "acceleration_y": acc[1],
                "yaw_rate": snap.ego_yaw_rate, "speed": snap.ego_speed, "steering": snap.ego_steering,
                "length": p.length, "width": p.width, "rear_axle_to_center": p.rear_axle_to_center}
        for k, v in vals.items():
            cols[f"ego_{k}"].append(float(v))
        lane = world.lanes.get(snap.ego_lane)
        cols["ego_lane_id"].append(snap.ego_lane)
        cols["ego_on_route"].append(snap.ego_lane in route_set)
        cols["route_lane_ids"].append(route)
        cols["speed_limit_mps"].append(None if lane is None else float(lane.speed_limit))
        cols["traffic_lights"].append([{"light_id": str(k), "state": str(v)} for k, v in sorted(snap.lights.items())])
        cols["agents"].append([
            {"id": str(world.agent_ids[i]), "class": str(world.agent_kind[i]), "x": float(snap.agent_xy[i, 0]),
             "y": float(snap.agent_xy[i, 1]), "heading": float(snap.agent_heading[i]),
             "vx": float(snap.agent_vel[i, 0]), "vy": float(snap.agent_vel[i, 1]),
             "length": float(world.agent_length[i]), "width": float(world.agent_width[i])}
            for i in range(n_agents)])
        plan = snap.plan_xy
        cols["plan_x"].append(None if plan is None else plan[:, 0].astype(float).tolist())
        cols["plan_y"].append(None if plan is None else plan[:, 1].astype(float).tolist())
        for k in METRIC_COLUMNS:
            v = metrics.get(k)
            cols[f"metric_{k}"].append(None if v is None or snap.frame < 0
                                       else float(v[min(snap.frame, len(v) - 1)]))
    assert all(len(v) == n for v in cols.values())

    result = _record_field(episode_record, "result")
    setup = world.setup
    meta = {
        "schema_version": SCHEMA_VERSION,
        "benchmark": "nuplan_like",
        "generator_version": GENERATOR_VERSION,
        "metric_version": METRIC_VERSION,
        "episode_id": _record_field(episode_record, "episode_id", ""),
        "policy": _record_field(episode_record, "policy", ""),
        "rollout": _record_field(episode_record, "rollout", 0),
        "scene_id": world.scene_id,
        "scenario_type": setup.scenario_type,
        "seed": int(setup.params.get("seed", getattr(scenario, "seed", -1))),
        "attempt": int(setup.params.get("attempt", 0)),
        "split": getattr(scenario, "split", ""),
        "dt_s": 0.1,
        "n_frames_scored": len(history),
        "done": bool(world.done),
        "failed": bool(_record_field(result, "failed", not world.done)),
        "reason": str(_record_field(result, "reason", "") or ""),
        "score": float(_record_field(result, "score", final.get("score", 0.0))),
        "components": {k: float(v) for k, v in dict(_record_field(result, "components", {}) or {}).items()},
        "recomputed": final,
        "ego": {"length": p.length, "width": p.width, "rear_axle_to_center": p.rear_axle_to_center,
                "wheelbase": p.wheelbase},
        "route_lane_ids": route,
        "stop_lines": [{"lane_id": f"{i[0]}:{i[1]}:{i[2]}", "s_m": float(s), "light_id": str(lt)}
                       for i, s, lt in setup.stop_lines],
        "crosswalks": [np.asarray(c, float).tolist() for c in setup.crosswalks],
        "red_light_violations": list(world.red_light_violations),
        "background_collisions": list(world.background_collisions),
        "units": "m, rad (CCW from +x), m/s, m/s^2, s",
    }
    table = pa.Table.from_pydict(cols, schema=_schema())
    return table.replace_schema_metadata({META_KEY: json.dumps(meta, sort_keys=True, default=_json_default)})


def _empty_table(episode_record: Any, why: str):
    """No states to write (the episode failed before its world existed): zero rows, the failure in the metadata."""
    import pyarrow as pa

    result = _record_field(episode_record, "result")
    reason = str(_record_field(result, "reason", "") or "")
    meta = {"schema_version": SCHEMA_VERSION, "benchmark": "nuplan_like", "generator_version": GENERATOR_VERSION,
            "metric_version": METRIC_VERSION, "episode_id": _record_field(episode_record, "episode_id", ""),
            "policy": _record_field(episode_record, "policy", ""),
            "rollout": _record_field(episode_record, "rollout", 0),
            "scene_id": _record_field(episode_record, "scene_id", ""),
            "scenario_type": _record_field(episode_record, "scenario_type", ""),
            "failed": True, "reason": reason or why, "note": why, "done": False, "n_frames_scored": 0,
            "score": float(_record_field(result, "score", 0.0) or 0.0)}
    table = pa.Table.from_pylist([], schema=_schema())
    return table.replace_schema_metadata({META_KEY: json.dumps(meta, sort_keys=True, default=_json_default)})


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def save_episode(benchmark: Any, episode_record: Any, out_dir: str | Path) -> Path:
    """Write the episode the ``benchmark`` just ran to ``out_dir / episode_filename(episode_id)`` (atomically).

    Args:
        benchmark: the :class:`~asscg.adapters.nuplan_like.benchmark.NuplanLikeBenchmark` (or the suite's
            ``.benchmark``) right after the episode, in the same process: its ``world`` holds the recorded states.
        episode_record: the runner's ``EpisodeRecord`` (or a dict with ``episode_id``, ``policy``, ``rollout``,
            ``result``); ``None`` writes the file under the scene id.
        out_dir: usually ``DIR/episodes``.

    Returns the file written. A failed episode (world not done) is written too: its states up to the failure,
    null metric columns, and ``failed``/``reason`` in the metadata.
    """
    import pyarrow.parquet as pq

    benchmark = getattr(benchmark, "benchmark", benchmark)  # accept the suite too
    table = episode_table(benchmark, episode_record)
    world = getattr(benchmark, "world", None)
    eid = (_record_field(episode_record, "episode_id", "") or _record_field(episode_record, "scene_id", "")
           or (world.scene_id if world is not None else "episode"))
    path = Path(out_dir) / episode_filename(eid)
    return atomic_write(path, lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def read_episode(path: str | Path):
    """(pyarrow table, metadata dict) of an episode file."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(META_KEY, b"{}"))
    return table, meta


def episode_states_from_table(table):
    """:class:`~asscg.adapters.nuplan_like.world.states.EpisodeStates` of the scored rows (the history: frames
    0..149 of a done episode in schema 2; every frame >= 0 in schema 1)."""
    d = table.filter(table.column("scored")).to_pydict()
    a = lambda k: np.asarray(d[k], dtype=np.float64)  # noqa: E731
    t = np.asarray(d["frame"], dtype=np.float64) * 0.1
    ego = EgoStates(t, np.stack([a("ego_rear_axle_x"), a("ego_rear_axle_y")], -1),
                    np.stack([a("ego_center_x"), a("ego_center_y")], -1), a("ego_heading"),
                    np.stack([a("ego_velocity_x"), a("ego_velocity_y")], -1),
                    np.stack([a("ego_acceleration_x"), a("ego_acceleration_y")], -1), a("ego_yaw_rate"),
                    float(d["ego_length"][0]), float(d["ego_width"][0]), float(d["ego_rear_axle_to_center"][0]))
    frames = d["agents"]
    if not frames or not frames[0]:
        return EpisodeStates(ego, AgentStates.empty(len(t)), 0.1)
    first = frames[0]
    g = lambda k: np.array([[ag[k] for ag in fr] for fr in frames], dtype=np.float64)  # noqa: E731
    agents = AgentStates([ag["id"] for ag in first], [ag["class"] for ag in first],
                         np.stack([g("x"), g("y")], -1), g("heading"), np.stack([g("vx"), g("vy")], -1),
                         [ag["length"] for ag in first], [ag["width"] for ag in first],
                         np.ones((len(t), len(first)), bool))
    return EpisodeStates(ego, agents, 0.1)


__all__ = ["SCHEMA_VERSION", "save_episode", "episode_table", "read_episode", "episode_states_from_table",
           "episode_filename"]
