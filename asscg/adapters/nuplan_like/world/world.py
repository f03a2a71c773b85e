"""The closed-loop world: one scene of highway-env traffic, the tracked ego, 10 Hz frames, recorded states.

Timing (``reference/highway_env.md`` §1.2): frames are 0.1 s; ``simulation_frequency`` must be 10 or 20 (a
multiple of 10) and sub-steps are counted here, never through highway-env's ``duration``/``truncated``. World time
starts at the 2 s warm-up: frames -20..-1 run under the warm-up controller (an IDM lane follower along the route),
frame 0 is the first planner decision, and :data:`N_FRAMES` = 150 decisions follow. States are recorded at every
frame boundary (frames -20..150), so planners get 2 s of history.

What the metrics get follows nuplan-devkit (``simulation/simulation.py``, ``history/simulation_history.py``):
its ``SimulationHistory`` holds one sample per planner call, the ego state the planner was called at, so it has
one state fewer than the expert log (all N scenario iterations): the state reached after the last decision is
not in it. Here :meth:`NuplanLikeWorld.history_states` = frames 0..149 (150 states, one per decision) is what
the episode is scored on, and :meth:`NuplanLikeWorld.episode_states` = frames 0..150 (151 states) is a full log,
what an expert rollout provides as the progress reference. The ego acceleration in those states is the devkit
bicycle's (:mod:`.ego`: centre acceleration (a + r (omega^2 + alpha)) along the heading [m/s^2], lateral 0);
planner observations keep the rigid-body one (a d + v omega n).

Background collisions (two non-ego objects overlapping) are recorded with their distance to the ego; the
scenario suite rejects scenes that have one within :data:`REJECT_RADIUS_M` of the ego.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .ego import EgoParams, EgoVehicle, TrajectoryTracker
from .idm import IDMPlanner
from .lanemap import Lane, LaneMap
from .observation import build_observation
from .scenarios._common import SceneSetup, lane_id
from .states import AgentStates, EgoStates, EpisodeStates
from .traffic import agent_kind
from .trajectory import Trajectory, TrajectoryError

DT = 0.1
N_FRAMES = 150
WARMUP_FRAMES = 20
REJECT_RADIUS_M = 50.0
PERCEPTION_RANGE_M = 80.0
LANE_RANGE_M = 80.0


class WorldError(RuntimeError):
    """The world was used out of order (stepping after the end, wrong simulation frequency)."""


@dataclass(frozen=True)
class LaneGeom:
    """A lane sampled into a polyline (simulator-free).

    Attributes:
        lane_id: ``"from:to:id"``.
        xy: [P, 2] centreline [m]; heading: [P] [rad]; s: [P] arc length [m].
        width: lane width [m]; speed_limit: [m/s].
        successors, predecessors, left, right: neighbouring lane ids.
        is_connector: True for lanes inside a junction; in_intersection: True if it lies in the junction area.
        roadblock_id: lanes of the same road segment share it (``"from:to"``).
    """

    lane_id: str
    xy: np.ndarray
    heading: np.ndarray
    s: np.ndarray
    width: float
    speed_limit: float
    successors: tuple = ()
    predecessors: tuple = ()
    left: str | None = None
    right: str | None = None
    is_connector: bool = False
    in_intersection: bool = False
    roadblock_id: str = ""


def sample_network(setup: SceneSetup, ds: float = 1.0) -> dict[str, LaneGeom]:
    """Sample every lane of the road network into polylines, with the lane graph."""
    net = setup.road.network
    lanes: dict[str, LaneGeom] = {}
    raw = {}
    for _from, tos in net.graph.items():
        for _to, group in tos.items():
            for i, lane in enumerate(group):
                n = max(2, int(np.ceil(lane.length / ds)) + 1)
                s = np.linspace(0.0, lane.length, n)
                xy = np.array([lane.position(si, 0.0) for si in s])
                hd = np.unwrap(np.array([lane.heading_at(si) for si in s]))
                raw[(_from, _to, i)] = (lane, s, xy, hd)
    for (f, t, i), (lane, s, xy, hd) in raw.items():
        n_group = len(net.graph[f][t])
        succ, pred = [], []
        for t2, g in net.graph.get(t, {}).items():
            succ += [lane_id((t, t2, j)) for j in range(len(g)) if len(g) != n_group or j == i]
        for f0, tos in net.graph.items():
            if f in tos:
                g = tos[f]
                pred += [lane_id((f0, f, j)) for j in range(len(g)) if len(g) != n_group or j == i]
        succ, pred = tuple(succ), tuple(pred)
        left = lane_id((f, t, i + 1)) if i + 1 < n_group else None
        right = lane_id((f, t, i - 1)) if i > 0 else None
        is_conn = (f, t, i) in setup.connectors
        in_int = is_conn
        if setup.junction_center is not None:
            mid = xy[len(xy) // 2]
            in_int = in_int or bool(np.linalg.norm(mid - setup.junction_center) < setup.junction_radius)
        lanes[lane_id((f, t, i))] = LaneGeom(lane_id((f, t, i)), xy, hd, s, float(lane.width_at(0.0)),
                                             float(lane.speed_limit), succ, pred, left, right, is_conn, in_int,
                                             f"{f}:{t}")
    return lanes


@dataclass
class FrameSnapshot:
    """The simulator state at one frame boundary (all arrays are copies)."""

    frame: int
    time_s: float
    ego_rear: np.ndarray
    ego_center: np.ndarray
    ego_heading: float
    ego_speed: float
    ego_vel: np.ndarray
    ego_acc: np.ndarray  # rigid-body a d + v omega n [m/s^2]: what planner observations carry
    ego_acc_devkit: np.ndarray  # (a + r (omega^2 + alpha)) d [m/s^2]: nuPlan's convention, what the metrics read
    ego_yaw_rate: float
    ego_steering: float
    ego_lane: str
    agent_xy: np.ndarray  # [M, 2]
    agent_heading: np.ndarray  # [M]
    agent_vel: np.ndarray  # [M, 2]
    lights: dict = field(default_factory=dict)
    plan_xy: np.ndarray | None = None


class NuplanLikeWorld:
    """One episode of one scene.

    Args:
        setup: the generator's scene (road, traffic, route, controllers, ego start).
        scene_id: for error messages and records.
        simulation_frequency: physics rate [Hz]: 10 or 20 (a multiple of the 10 Hz frame rate).
        ego_params: ego geometry and limits.
        warmup_frames: frames simulated before frame 0 (2 s of history at 20).
    """

    def __init__(self, setup: SceneSetup, scene_id: str = "", simulation_frequency: int = 10,
                 ego_params: EgoParams = EgoParams(), warmup_frames: int = WARMUP_FRAMES, n_frames: int = N_FRAMES):
        if simulation_frequency not in (10, 20, 30, 40):
            raise WorldError(f"simulation_frequency must be a multiple of 10 Hz (10, 20, ...), got "
                             f"{simulation_frequency}; other values silently slow down time in highway-env")
        self.setup = setup
        self.scene_id = scene_id
        self.substeps = simulation_frequency // 10
        self.n_frames = n_frames
        self.road = setup.road
        self.ego = EgoVehicle(self.road, setup.ego_rear_xy, setup.ego_heading, setup.ego_speed, ego_params)
        self.road.vehicles.insert(0, self.ego)
        self.agents = [v for v in self.road.vehicles if v is not self.ego]
        self.agent_ids = [getattr(v, "agent_id", f"a{i}") or f"a{i}" for i, v in enumerate(self.agents)]
        self.agent_kind = [agent_kind(v, "vehicle") for v in self.agents]
        self.agent_length = np.array([v.LENGTH for v in self.agents], dtype=np.float64)
        self.agent_width = np.array([v.WIDTH for v in self.agents], dtype=np.float64)
        self.tracker = TrajectoryTracker(dt=DT)
        self.lanes = sample_network(setup)
        self.route_ids = tuple(lane_id(i) for i in setup.route)
        self.time_s = 0.0
        self.frame = -warmup_frames
        self.snapshots: list[FrameSnapshot] = []
        self.background_collisions: list[dict] = []
        self.red_light_violations: list[dict] = []
        self._crashed: set[int] = set()
        self._stop_progress: dict = {}
        self.plans: list[Trajectory] = []
        for c in setup.controllers:
            c.update(self.time_s)
        self._record(None)
        if warmup_frames > 0:
            warm = IDMPlanner(cruise_speed=setup.warmup_speed, keep_lane=True)  # the warm-up controller
            warm.reset(None)
            for _ in range(warmup_frames):
                self.step(warm.plan(build_observation(self)), _warmup=True)

    # -- stepping ------------------------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.frame >= self.n_frames

    def step(self, plan: Trajectory, _warmup: bool = False) -> None:
        """Track ``plan`` for one 0.1 s frame."""
        if self.done:
            raise WorldError(f"scene {self.scene_id}: step() after the last frame ({self.n_frames})")
        if not isinstance(plan, Trajectory):
            raise TrajectoryError(f"scene {self.scene_id}: plan must be a Trajectory, got {type(plan).__name__}")
        accel, steer = self.tracker.control(self.ego, plan)
        self.ego.command(accel, steer, DT)
        h = DT / self.substeps
        for _ in range(self.substeps):
            for c in self.setup.controllers:
                c.update(self.time_s)
            self.road.act()
            self.road.step(h)
            self.time_s += h
            self._check_collisions()
        self._check_red_lights()
        self.frame += 1
        self.time_s = round(self.time_s, 9)
        self._record(plan)

    def _check_collisions(self) -> None:
        for i, v in enumerate(self.agents):
            if v.crashed and i not in self._crashed:
                self._crashed.add(i)
                d_ego = float(np.linalg.norm(v.position - self.ego.position))
                near_ego = d_ego < 0.5 * (v.diagonal + self.ego.diagonal) + 1.0
                if not near_ego:
                    self.background_collisions.append({"frame": self.frame, "agent": self.agent_ids[i],
                                                       "distance_to_ego_m": d_ego})

    def _check_red_lights(self) -> None:
        if not self.setup.stop_lines:
            return
        states = {lt.light_id: lt.state_at(self.time_s) for lt in self.setup.lights}
        front = self.ego.rear_xy + self.ego.params.wheelbase * np.array([np.cos(self.ego.heading),
                                                                          np.sin(self.ego.heading)])
        for idx, s_line, light in self.setup.stop_lines:
            lane = self.road.network.get_lane(idx)
            s, lat = lane.local_coordinates(front)
            key = (idx, s_line)
            prev = self._stop_progress.get(key)
            self._stop_progress[key] = s
            if prev is not None and abs(lat) < lane.width_at(s) / 2 + 0.5 and prev < s_line <= s:
                if states.get(light) == "red":
                    self.red_light_violations.append({"frame": self.frame + 1, "lane": lane_id(idx)})

    def _record(self, plan: Trajectory | None) -> None:
        e = self.ego
        if self.agents:
            xy = np.array([v.position for v in self.agents], dtype=np.float64)
            hd = np.array([v.heading for v in self.agents], dtype=np.float64)
            vel = np.array([v.velocity for v in self.agents], dtype=np.float64)
        else:
            xy, hd, vel = np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
        lights = {lt.light_id: lt.state_at(self.time_s) for lt in self.setup.lights}
        self.snapshots.append(FrameSnapshot(
            self.frame, self.time_s, e.rear_xy.copy(), e.position.copy(), float(e.heading), float(e.speed),
            e.center_velocity(), e.rigid_center_acceleration(), e.center_acceleration(), float(e.yaw_rate),
            float(e.steering),
            lane_id(e.lane_index), xy, hd, vel, lights, None if plan is None else plan.xy.copy()))

    # -- views -----------------------------------------------------------------------------------------------------
    def episode_snapshots(self) -> list[FrameSnapshot]:
        """Snapshots of frames 0..current (the episode's full log: the state before each decision and the state
        after the last one)."""
        return [s for s in self.snapshots if s.frame >= 0]

    def history_snapshots(self) -> list[FrameSnapshot]:
        """Snapshots of frames 0..current-1: the states the planner was called at (one per decision taken), the
        devkit's ``SimulationHistory``. The last recorded state (after the last decision) is not among them."""
        return [s for s in self.snapshots if 0 <= s.frame < self.frame]

    def light_states(self) -> dict[str, str]:
        return {lt.light_id: lt.state_at(self.time_s) for lt in self.setup.lights}

    def agent_box(self, i: int) -> tuple[float, float]:
        return float(self.agent_length[i]), float(self.agent_width[i])


# -- conversion into the metrics' simulator-free types --------------------------------------------------------------
def lane_map_from_lanes(lanes: dict[str, LaneGeom], setup: SceneSetup):
    """A :class:`~asscg.adapters.nuplan_like.world.lanemap.LaneMap` snapshot of the scene's road network."""
    out = []
    for g in lanes.values():
        out.append(Lane(lane_id=g.lane_id, centerline=g.xy, width=g.width, speed_limit=g.speed_limit,
                        successors=g.successors, predecessors=g.predecessors, is_connector=g.is_connector,
                        in_intersection=g.in_intersection, left_id=g.left, right_id=g.right,
                        roadblock_id=g.roadblock_id))
    polys = ()
    if setup.junction_center is not None:
        c, r = setup.junction_center, setup.junction_radius
        polys = (np.array([[c[0] - r, c[1] - r], [c[0] + r, c[1] - r], [c[0] + r, c[1] + r], [c[0] - r, c[1] + r]]),)
    return LaneMap(tuple(out), intersection_polygons=polys)


def states_from_snapshots(snaps: list[FrameSnapshot], world: "NuplanLikeWorld"):
    """:class:`~asscg.adapters.nuplan_like.world.states.EpisodeStates` of the given snapshots (frame order); the
    ego's acceleration is the devkit convention's (``FrameSnapshot.ego_acc_devkit``)."""
    p = world.ego.params
    t = np.array([s.frame * DT for s in snaps])
    ego = EgoStates(t, np.array([s.ego_rear for s in snaps]), np.array([s.ego_center for s in snaps]),
                    np.array([s.ego_heading for s in snaps]), np.array([s.ego_vel for s in snaps]),
                    np.array([s.ego_acc_devkit for s in snaps]), np.array([s.ego_yaw_rate for s in snaps]), p.length,
                    p.width, p.rear_axle_to_center)
    m = len(world.agents)
    if m == 0:
        agents = AgentStates.empty(len(snaps))
    else:
        agents = AgentStates(np.array(world.agent_ids, object), np.array(world.agent_kind, object),
                             np.stack([s.agent_xy for s in snaps]), np.stack([s.agent_heading for s in snaps]),
                             np.stack([s.agent_vel for s in snaps]), world.agent_length, world.agent_width,
                             np.ones((len(snaps), m), bool))
    return EpisodeStates(ego, agents, DT)


def _lane_map(self):
    cached = getattr(self, "_lane_map_cache", None)
    if cached is None:
        cached = lane_map_from_lanes(self.lanes, self.setup)
        self._lane_map_cache = cached
    return cached


def _episode_states(self):
    """EpisodeStates of frames 0..current (the full log; an expert rollout's is the progress reference)."""
    return states_from_snapshots(self.episode_snapshots(), self)


def _history_states(self):
    """EpisodeStates of frames 0..current-1, the states at planner calls: what an episode is scored on (150
    states once done, one fewer than the expert log's 151, as in the devkit)."""
    return states_from_snapshots(self.history_snapshots(), self)


NuplanLikeWorld.lane_map = _lane_map
NuplanLikeWorld.episode_states = _episode_states
NuplanLikeWorld.history_states = _history_states
