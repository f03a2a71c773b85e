"""Recorded episode states: what the closed-loop world logs and what the metrics read.

Everything is in one fixed world frame: positions [m], headings [rad] (counter-clockwise from +x), velocities
[m/s] and accelerations [m/s^2] as world-frame vectors. Frames are indexed t = 0..T-1 at ``EpisodeStates.dt``.

The world builds these from its simulator at the end of an episode (or incrementally) and passes them, with a
:class:`~asscg.adapters.nuplan_like.world.lanemap.LaneMap` and an :class:`ExpertRoute`, to
``asscg.adapters.nuplan_like.metrics.score_episode``. Nothing here knows about the simulator.

Box corners are returned in the devkit's order FL, RL, RR, FR (``OrientedBox.all_corners``), so that the front
edge is corners 0 and 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

AGENT_KINDS = ("vehicle", "pedestrian", "bicycle", "static")


class StatesError(ValueError):
    """A recorded state array has the wrong shape, dtype or contains NaN/inf."""


def _arr(value, name: str, shape: tuple, *, finite: bool = True, dtype=np.float64) -> np.ndarray:
    """Validate ``value`` against ``shape`` (``None`` = any size) and return it as a read-only array."""
    arr = np.array(value, dtype=dtype, copy=True)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "[" + ",".join("*" if s is None else str(s) for s in shape) + "]"
        raise StatesError(f"{name} must have shape {want}, got {arr.shape}")
    if finite and dtype is not bool and not np.all(np.isfinite(arr)):
        raise StatesError(f"{name} contains NaN or inf")
    arr.setflags(write=False)
    return arr


def _positive(value, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise StatesError(f"{name} must be finite and > 0, got {value}")
    return value


def box_corners(center_xy: np.ndarray, heading: np.ndarray, length, width) -> np.ndarray:
    """Corners of oriented rectangles in devkit order FL, RL, RR, FR.

    Args:
        center_xy: [..., 2] box centres [m].
        heading: [...] headings [rad].
        length: [...] or scalar box lengths [m] (along the heading).
        width: [...] or scalar box widths [m].

    Returns:
        [..., 4, 2] corner positions [m].
    """
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = np.asarray(length) / 2.0, np.asarray(width) / 2.0
    fwd = np.stack([c, s], -1) * np.asarray(hl)[..., None]
    left = np.stack([-s, c], -1) * np.asarray(hw)[..., None]
    ctr = np.asarray(center_xy)
    return np.stack([ctr + fwd + left, ctr - fwd + left, ctr - fwd - left, ctr + fwd - left], axis=-2)


@dataclass(frozen=True)
class EgoStates:
    """The ego vehicle's recorded states, one row per frame.

    Attributes:
        time_s: [T] timestamps [s], strictly increasing.
        rear_axle_xy: [T, 2] rear-axle position [m] (the devkit's ``ego_state.rear_axle``).
        center_xy: [T, 2] geometric centre of the box [m] (``ego_state.center``); must equal
            ``rear_axle_xy + rear_axle_to_center * (cos heading, sin heading)`` up to 1 cm.
        heading: [T] heading [rad] (same for rear axle and centre).
        velocity_xy: [T, 2] velocity of the centre, world frame [m/s].
        acceleration_xy: [T, 2] acceleration of the centre, world frame [m/s^2].
        yaw_rate: [T] yaw rate [rad/s].
        length: box length [m].
        width: box width [m].
        rear_axle_to_center: distance from the rear axle to the centre along the heading [m] (>= 0).
    """

    time_s: np.ndarray
    rear_axle_xy: np.ndarray
    center_xy: np.ndarray
    heading: np.ndarray
    velocity_xy: np.ndarray
    acceleration_xy: np.ndarray
    yaw_rate: np.ndarray
    length: float
    width: float
    rear_axle_to_center: float

    def __post_init__(self):
        time_s = _arr(self.time_s, "EgoStates.time_s", (None,))
        n = time_s.shape[0]
        if n < 1:
            raise StatesError("EgoStates.time_s must have at least one frame")
        if n > 1 and not np.all(np.diff(time_s) > 0):
            raise StatesError("EgoStates.time_s must be strictly increasing")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        set_("time_s", time_s)
        for key in ("rear_axle_xy", "center_xy", "velocity_xy", "acceleration_xy"):
            set_(key, _arr(getattr(self, key), f"EgoStates.{key}", (n, 2)))
        for key in ("heading", "yaw_rate"):
            set_(key, _arr(getattr(self, key), f"EgoStates.{key}", (n,)))
        set_("length", _positive(self.length, "EgoStates.length"))
        set_("width", _positive(self.width, "EgoStates.width"))
        r = float(self.rear_axle_to_center)
        if not np.isfinite(r) or r < 0:
            raise StatesError(f"EgoStates.rear_axle_to_center must be finite and >= 0, got {r}")
        set_("rear_axle_to_center", r)
        expected = self.rear_axle_xy + r * self.direction
        err = np.abs(expected - self.center_xy).max()
        if err > 1e-2:
            raise StatesError(
                f"EgoStates.center_xy disagrees with rear_axle_xy + rear_axle_to_center * heading by {err:.3f} m"
            )

    @classmethod
    def from_center(cls, time_s, center_xy, heading, velocity_xy, acceleration_xy, yaw_rate, *, length=4.8,
                    width=2.0, rear_axle_to_center=1.5) -> "EgoStates":
        """Build from centre poses; the rear axle is derived. Defaults match a mid-size car [m]."""
        center_xy, heading = np.asarray(center_xy, float), np.asarray(heading, float)
        rear = center_xy - rear_axle_to_center * np.stack([np.cos(heading), np.sin(heading)], -1)
        return cls(time_s, rear, center_xy, heading, velocity_xy, acceleration_xy, yaw_rate, length, width,
                   rear_axle_to_center)

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def direction(self) -> np.ndarray:
        """[T, 2] unit heading vectors."""
        return np.stack([np.cos(self.heading), np.sin(self.heading)], -1)

    @property
    def rear_axle_velocity_xy(self) -> np.ndarray:
        """[T, 2] rear-axle velocity, world frame [m/s], by rigid-body kinematics v_r = v_c - omega x r."""
        r = self.rear_axle_to_center
        normal = np.stack([-np.sin(self.heading), np.cos(self.heading)], -1)
        return self.velocity_xy - (self.yaw_rate * r)[:, None] * normal

    @property
    def speed(self) -> np.ndarray:
        """[T] speed [m/s] as the devkit's ``dynamic_car_state.speed``: the rear-axle velocity magnitude."""
        return np.linalg.norm(self.rear_axle_velocity_xy, axis=-1)

    def to_ego_frame(self, vectors_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Longitudinal and lateral components ([T] each) of world-frame vectors [T, 2] (devkit projections)."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        return c * vectors_xy[:, 0] + s * vectors_xy[:, 1], -s * vectors_xy[:, 0] + c * vectors_xy[:, 1]

    @property
    def lon_lat_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """([T], [T]) longitudinal and lateral centre velocity in the ego frame [m/s]."""
        return self.to_ego_frame(self.velocity_xy)

    @property
    def lon_lat_acceleration(self) -> tuple[np.ndarray, np.ndarray]:
        """([T], [T]) longitudinal and lateral centre acceleration in the ego frame [m/s^2]
        (the devkit's ``center_acceleration_2d.x`` / ``.y``)."""
        return self.to_ego_frame(self.acceleration_xy)

    def corners(self) -> np.ndarray:
        """[T, 4, 2] box corners [m] in devkit order FL, RL, RR, FR."""
        return box_corners(self.center_xy, self.heading, self.length, self.width)

    def slice(self, stop: int) -> "EgoStates":
        """The first ``stop`` frames."""
        return EgoStates(self.time_s[:stop], self.rear_axle_xy[:stop], self.center_xy[:stop], self.heading[:stop],
                         self.velocity_xy[:stop], self.acceleration_xy[:stop], self.yaw_rate[:stop], self.length,
                         self.width, self.rear_axle_to_center)


@dataclass(frozen=True)
class AgentStates:
    """Every other object of the episode (tracks), padded to a fixed set of M tracks.

    A track that is absent at a frame (not spawned yet, left the scene) has ``present[t, m] = False``; its array
    entries at that frame are ignored (NaN allowed there, replaced by 0).

    Attributes:
        ids: [M] unique track identifiers (converted to str).
        kind: [M] object class, each one of ``AGENT_KINDS``: "vehicle", "pedestrian", "bicycle" or "static"
            (static objects: parked props, cones, barriers; the devkit's non-``Agent`` objects).
        center_xy: [T, M, 2] box centres [m].
        heading: [T, M] headings [rad].
        velocity_xy: [T, M, 2] world-frame velocities [m/s] (ignored for "static").
        length: [M] box lengths [m].
        width: [M] box widths [m].
        present: [T, M] bool, True where the track exists at that frame.
    """

    ids: np.ndarray
    kind: np.ndarray
    center_xy: np.ndarray
    heading: np.ndarray
    velocity_xy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    present: np.ndarray

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen dataclass
        ids = np.array([str(i) for i in np.asarray(self.ids, dtype=object).reshape(-1)], dtype=object)
        m = ids.shape[0]
        if len(set(ids.tolist())) != m:
            raise StatesError("AgentStates.ids must be unique")
        kind = np.array([str(k) for k in np.asarray(self.kind, dtype=object).reshape(-1)], dtype=object)
        if kind.shape[0] != m:
            raise StatesError(f"AgentStates.kind has {kind.shape[0]} entries for {m} ids")
        bad = sorted(set(kind.tolist()) - set(AGENT_KINDS))
        if bad:
            raise StatesError(f"AgentStates.kind has unknown classes {bad}; allowed {AGENT_KINDS}")
        present = _arr(self.present, "AgentStates.present", (None, m), dtype=bool)
        t = present.shape[0]
        for key, shape in (("center_xy", (t, m, 2)), ("heading", (t, m)), ("velocity_xy", (t, m, 2))):
            arr = _arr(getattr(self, key), f"AgentStates.{key}", shape, finite=False)
            mask = present if arr.ndim == 2 else present[..., None]
            if not np.all(np.isfinite(arr) | ~mask):
                raise StatesError(f"AgentStates.{key} contains NaN or inf at a frame where the track is present")
            arr = np.where(mask, arr, 0.0)
            arr.setflags(write=False)
            set_(key, arr)
        for key in ("length", "width"):
            arr = _arr(getattr(self, key), f"AgentStates.{key}", (m,))
            if np.any(arr <= 0):
                raise StatesError(f"AgentStates.{key} must be > 0")
            set_(key, arr)
        ids.setflags(write=False)
        kind.setflags(write=False)
        set_("ids", ids)
        set_("kind", kind)
        set_("present", present)

    @classmethod
    def empty(cls, n_frames: int) -> "AgentStates":
        """No tracks at all, for ``n_frames`` frames."""
        return cls(np.zeros(0, object), np.zeros(0, object), np.zeros((n_frames, 0, 2)), np.zeros((n_frames, 0)),
                   np.zeros((n_frames, 0, 2)), np.zeros(0), np.zeros(0), np.zeros((n_frames, 0), bool))

    @property
    def n_frames(self) -> int:
        return int(self.present.shape[0])

    @property
    def n_tracks(self) -> int:
        return int(self.ids.shape[0])

    @property
    def is_static(self) -> np.ndarray:
        """[M] True for non-agent objects (the devkit's static objects: always "stopped")."""
        return self.kind == "static"

    @property
    def speed(self) -> np.ndarray:
        """[T, M] speed [m/s]; 0 for static objects (devkit: non-``Agent`` objects have no velocity)."""
        return np.where(self.is_static[None, :], 0.0, np.linalg.norm(self.velocity_xy, axis=-1))

    def corners(self) -> np.ndarray:
        """[T, M, 4, 2] box corners [m] in devkit order FL, RL, RR, FR."""
        return box_corners(self.center_xy, self.heading, self.length[None, :], self.width[None, :])


@dataclass(frozen=True)
class EpisodeStates:
    """One episode's recorded states: the ego and all tracks over the same T frames.

    Attributes:
        ego: the ego's states.
        agents: all other objects (``AgentStates.empty(T)`` when there are none).
        dt: nominal frame period [s]; must match the mean step of ``ego.time_s`` to 1 %.
    """

    ego: EgoStates
    agents: AgentStates
    dt: float = 0.1

    def __post_init__(self):
        if not isinstance(self.ego, EgoStates):
            raise StatesError(f"EpisodeStates.ego must be EgoStates, got {type(self.ego).__name__}")
        if not isinstance(self.agents, AgentStates):
            raise StatesError(f"EpisodeStates.agents must be AgentStates, got {type(self.agents).__name__}")
        if self.agents.n_frames != self.ego.n_frames:
            raise StatesError(
                f"EpisodeStates.agents has {self.agents.n_frames} frames, ego has {self.ego.n_frames}"
            )
        dt = _positive(self.dt, "EpisodeStates.dt")
        object.__setattr__(self, "dt", dt)
        if self.ego.n_frames > 1:
            mean_dt = float(np.diff(self.ego.time_s).mean())
            if abs(mean_dt - dt) > 0.01 * dt:
                raise StatesError(f"EpisodeStates.dt = {dt} s but ego.time_s steps by {mean_dt:.4f} s on average")

    @property
    def n_frames(self) -> int:
        return self.ego.n_frames


@dataclass(frozen=True)
class ExpertRoute:
    """The expert's route and driven states, the reference of ``ego_progress_along_expert_route``.

    The devkit reduces the expert's driven poses to the sequence of roadblocks it visits and measures progress
    along their baselines. Here the route is the ordered chain of lanes the expert drove (each lane the
    successor of the previous one); lanes of the same ``Lane.roadblock_id`` count as the same route element, so
    the ego may drive a parallel lane of the route and still make progress.

    Attributes:
        lane_ids: ordered lane ids of the expert's route (first = where the expert starts). Empty means "no
            expert route" (e.g. a car park): the progress ratio is then 1, as in the devkit.
        expert: the expert's driven states (e.g. its rollout in the same scene); ``None`` if unavailable, in
            which case ``expert_progress_m`` must be given.
        expert_progress_m: the expert's total progress along the route [m]; computed from ``expert`` when None.
    """

    lane_ids: tuple[str, ...] = ()
    expert: EgoStates | None = None
    expert_progress_m: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "lane_ids", tuple(str(i) for i in self.lane_ids))
        if self.expert is not None and not isinstance(self.expert, EgoStates):
            raise StatesError(f"ExpertRoute.expert must be EgoStates or None, got {type(self.expert).__name__}")
        if self.expert_progress_m is not None:
            value = float(self.expert_progress_m)
            if not np.isfinite(value):
                raise StatesError("ExpertRoute.expert_progress_m must be finite")
            object.__setattr__(self, "expert_progress_m", value)
        if self.lane_ids and self.expert is None and self.expert_progress_m is None:
            raise StatesError("ExpertRoute needs expert states or expert_progress_m when lane_ids is not empty")

    @property
    def has_route(self) -> bool:
        return len(self.lane_ids) > 0
