"""The planner output of the nuPlan-like world: timed rear-axle poses, as in nuPlan's ``AbstractTrajectory``.

A planner returns a :class:`Trajectory` each frame: poses relative in time to "now" (``time_s[0] >= 0``), in the
world frame, covering at least :data:`MIN_HORIZON_S` (nuPlan's competition rule: >= 8 s and >= 2 poses). The
tracker (:mod:`asscg.adapters.nuplan_like.world.ego`) follows it for one frame, then the planner is asked again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_HORIZON_S = 8.0
"""Shortest accepted horizon [s] (nuPlan: the trajectory must cover >= 8 s)."""

_HORIZON_TOL = 1e-6


class TrajectoryError(ValueError):
    """A planner returned a trajectory that breaks the contract (shape, NaN/inf, time order, horizon)."""


@dataclass(frozen=True)
class Trajectory:
    """A timed sequence of rear-axle poses.

    Attributes:
        time_s: [K] times relative to the current frame [s], strictly increasing, ``time_s[0] >= 0``,
            ``time_s[-1] >= 8``.
        xy: [K, 2] rear-axle positions in the world frame [m].
        heading: [K] headings [rad] (counter-clockwise from +x).
        scene: scene id, used only in error messages.
    """

    time_s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    scene: str = ""

    def __post_init__(self):
        where = f"scene {self.scene or '?'}: Trajectory"
        arrs = {}
        for name in ("time_s", "xy", "heading"):
            try:
                arr = np.array(getattr(self, name), dtype=np.float64, copy=True)
            except (TypeError, ValueError) as exc:
                raise TrajectoryError(f"{where}.{name} is not a numeric array ({exc})") from None
            arrs[name] = arr
        t, xy, h = arrs["time_s"], arrs["xy"], arrs["heading"]
        if t.ndim != 1 or t.shape[0] < 2:
            raise TrajectoryError(f"{where}.time_s must have shape [K] with K >= 2, got {t.shape}")
        k = t.shape[0]
        if xy.shape != (k, 2):
            raise TrajectoryError(f"{where}.xy must have shape [{k}, 2], got {xy.shape}")
        if h.shape != (k,):
            raise TrajectoryError(f"{where}.heading must have shape [{k}], got {h.shape}")
        for name, arr in arrs.items():
            if not np.all(np.isfinite(arr)):
                bad = int(np.argwhere(~np.isfinite(arr.reshape(k, -1)).any(axis=1))[0, 0])
                raise TrajectoryError(f"{where}.{name} contains NaN or inf (first at pose {bad})")
        if t[0] < -_HORIZON_TOL:
            raise TrajectoryError(f"{where}.time_s must start at >= 0 s (relative to now), got {t[0]:.3f}")
        if not np.all(np.diff(t) > 0):
            raise TrajectoryError(f"{where}.time_s must be strictly increasing")
        if t[-1] < MIN_HORIZON_S - _HORIZON_TOL:
            raise TrajectoryError(
                f"{where}.time_s horizon is {t[-1]:.2f} s, shorter than the required {MIN_HORIZON_S:.0f} s"
            )
        for name, arr in arrs.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_states(cls, time_s, xy, heading, scene: str = "") -> "Trajectory":
        return cls(np.asarray(time_s), np.asarray(xy), np.asarray(heading), scene)

    @property
    def horizon_s(self) -> float:
        return float(self.time_s[-1])

    def interpolate(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Poses at ``times`` [s] (linear in xy, unwrapped heading); clamped at both ends."""
        times = np.asarray(times, dtype=np.float64)
        x = np.interp(times, self.time_s, self.xy[:, 0])
        y = np.interp(times, self.time_s, self.xy[:, 1])
        h = np.interp(times, self.time_s, np.unwrap(self.heading))
        return np.stack([x, y], -1), h

    def to_ego_frame(self, origin_xy: np.ndarray, origin_heading: float) -> np.ndarray:
        """[K, 3] poses (x, y, heading) in the frame of the given rear-axle pose."""
        c, s = np.cos(origin_heading), np.sin(origin_heading)
        d = self.xy - np.asarray(origin_xy, float)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                         _wrap(self.heading - origin_heading)], -1)

    @classmethod
    def from_ego_frame(cls, time_s, poses: np.ndarray, origin_xy, origin_heading: float, scene: str = ""):
        """Build from [K, 3] ego-frame poses (x forward, y left, heading)."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise TrajectoryError(f"scene {scene or '?'}: ego-frame poses must have shape [K, 3], got {poses.shape}")
        c, s = np.cos(origin_heading), np.sin(origin_heading)
        x = origin_xy[0] + c * poses[:, 0] - s * poses[:, 1]
        y = origin_xy[1] + s * poses[:, 0] + c * poses[:, 1]
        return cls(np.asarray(time_s, float), np.stack([x, y], -1), poses[:, 2] + origin_heading, scene)


def _wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
