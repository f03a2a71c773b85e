"""NAVSIM v1.1's trajectory simulation, batched: resample to 10 Hz, track with LQR, propagate a kinematic bicycle.

``poses`` [N, 8, 3] (x, y, heading at +0.5 .. +4.0 s, ego frame) are prepended with the initial pose, linearly
interpolated to 41 states at 0.1 s, then tracked for 40 steps of 0.1 s by nuPlan's ``BatchLQRTracker``
(decoupled longitudinal / lateral one-step LQR over a 10-step horizon, velocity and curvature profiles fitted to
the reference poses by regularised least squares, stopping P-controller below 0.2 m/s) driving
``BatchKinematicBicycleModel`` (rear axle, first-order command lags 0.2 s / 0.05 s, steering <= pi/3, forward
Euler). Vehicle: nuPlan's Pacifica.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import N_POSES, POSE_DT, wrap

DT = 0.1
N_SIM = 40  # steps of 0.1 s: 41 states t = 0 .. 4 s
WHEEL_BASE = 3.089
LENGTH, WIDTH = 5.176, 2.297  # Pacifica: front 4.049 + rear 1.127 [m]
REAR_TO_CENTER = 0.5 * (4.049 - 1.127)  # rear axle to box centre [m]
MAX_STEER = np.pi / 3
ACCEL_TAU, STEER_TAU = 0.2, 0.05  # [s]
Q_LON, R_LON = 10.0, 1.0
Q_LAT, R_LAT = np.array([1.0, 10.0, 0.0]), 1.0
HORIZON = 10
JERK_PENALTY, CURVATURE_RATE_PENALTY = 1e-4, 1e-2
STOP_VELOCITY, STOP_GAIN = 0.2, 0.5


class TrajectoryInputError(ValueError):
    """A trajectory that cannot be scored: wrong shape or NaN/inf."""


def check_poses(poses, where: str = "trajectory") -> np.ndarray:
    """[N, 8, 3] or [8, 3] float64 poses, or a clear error (shape, NaN)."""
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (N_POSES, 3):
        raise TrajectoryInputError(f"{where}: poses must have shape [{N_POSES}, 3] (x, y, heading at 0.5 s steps), "
                                   f"got {np.shape(poses)}")
    if not np.all(np.isfinite(arr)):
        raise TrajectoryInputError(f"{where}: poses contain NaN or inf")
    return arr


def interpolate(poses: np.ndarray) -> np.ndarray:
    """[N, 8, 3] -> [N, 41, 3] reference states at 0.1 s, starting with the origin pose (t = 0)."""
    n = poses.shape[0]
    full = np.concatenate([np.zeros((n, 1, 3)), poses], 1)
    full[..., 2] = np.unwrap(full[..., 2], axis=1)
    t_src = np.arange(N_POSES + 1) * POSE_DT
    t = np.arange(N_SIM + 1) * DT
    out = np.empty((n, len(t), 3))
    for j in range(3):
        out[..., j] = np.stack([np.interp(t, t_src, full[i, :, j]) for i in range(n)])
    return out


@dataclass
class SimStates:
    """Simulated rear-axle states [N, 41]: x, y, heading [m, rad], speed [m/s], acceleration [m/s^2], steering
    angle [rad], yaw rate [rad/s]."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    steer: np.ndarray
    yaw_rate: np.ndarray

    def center(self) -> np.ndarray:
        """[N, 41, 2] box centres."""
        return np.stack([self.x + REAR_TO_CENTER * np.cos(self.heading),
                         self.y + REAR_TO_CENTER * np.sin(self.heading)], -1)


def _ls_matrices(n: int):
    """Cumulative-sum design blocks of the profile fits: value_k = z0 + dt * sum_{j<k} z_{j+1}."""
    m = np.zeros((n, n))
    m[:, 0] = 1.0
    for k in range(n):
        m[k, 1:k + 1] = DT
    return m


_CUM = _ls_matrices(HORIZON)


def fit_profiles(ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity [N, H] and curvature [N, H] profiles fitted to reference poses [N, H+1, 3] (nuPlan
    ``get_velocity_curvature_profiles_with_derivatives_from_poses``: least squares with jerk / curvature-rate
    penalties)."""
    d = np.diff(ref[..., :2], axis=1)  # [N, H, 2]
    h = ref[:, :-1, 2]
    # displacement_k ~ dt * v_k * (cos h_k, sin h_k), v = CUM @ z
    a = DT * np.concatenate([np.cos(h)[..., None] * _CUM[None], np.sin(h)[..., None] * _CUM[None]], 1)  # [N, 2H, H]
    y = np.concatenate([d[..., 0], d[..., 1]], 1)
    diff = np.diff(np.eye(HORIZON - 1), axis=0)  # penalise changes of acceleration (jerk)
    pen = np.zeros((HORIZON, HORIZON))
    pen[1:, 1:] = JERK_PENALTY * diff.T @ diff
    ata = np.einsum("nki,nkj->nij", a, a) + pen[None]
    z = np.linalg.solve(ata, np.einsum("nki,nk->ni", a, y)[..., None])[..., 0]
    v = z @ _CUM.T  # [N, H]
    # heading displacement_k ~ dt * v_k * kappa_k, kappa = CUM @ w
    dh = wrap(np.diff(ref[..., 2], axis=1))
    b = DT * v[..., None] * _CUM[None]
    pen2 = np.zeros((HORIZON, HORIZON))
    pen2[1:, 1:] = CURVATURE_RATE_PENALTY * np.eye(HORIZON - 1)
    btb = np.einsum("nki,nkj->nij", b, b) + pen2[None] + 1e-9 * np.eye(HORIZON)[None]
    w = np.linalg.solve(btb, np.einsum("nki,nk->ni", b, dh)[..., None])[..., 0]
    return v, w @ _CUM.T


def _lateral_gain(v_prof: np.ndarray, k_prof: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Steering-rate command [N] of the one-step lateral LQR with the input held over the horizon."""
    n = v_prof.shape[0]
    a = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    b = np.zeros((n, 3))
    g = np.zeros((n, 3))
    for k in range(HORIZON):
        v, kap = v_prof[:, k], k_prof[:, k]
        step = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        step[:, 0, 1] = v * DT
        step[:, 1, 2] = v * DT / WHEEL_BASE
        aff = np.zeros((n, 3))
        aff[:, 1] = -v * kap * DT
        a = step @ a
        b = np.einsum("nij,nj->ni", step, b) + np.array([0.0, 0.0, DT])
        g = np.einsum("nij,nj->ni", step, g) + aff
    err = np.einsum("nij,nj->ni", a, state) + g
    err[:, 1:] = wrap(err[:, 1:])
    q = Q_LAT
    return -((b * q * err).sum(1)) / ((b * q * b).sum(1) + R_LAT)


def simulate(poses, v0: float, a0: float = 0.0, steer0: float = 0.0) -> SimStates:
    """Track [N, 8, 3] poses from the initial state (origin, speed v0 [m/s], acceleration a0, steering steer0)."""
    poses = check_poses(poses)
    ref = interpolate(poses)
    n = ref.shape[0]
    x, y, h = np.zeros(n), np.zeros(n), np.zeros(n)
    v, acc, st = np.full(n, float(v0)), np.full(n, float(a0)), np.full(n, float(steer0))
    out = {k: np.zeros((n, N_SIM + 1)) for k in ("x", "y", "heading", "speed", "accel", "steer", "yaw_rate")}

    def record(k):
        for key, val in (("x", x), ("y", y), ("heading", h), ("speed", v), ("accel", acc), ("steer", st)):
            out[key][:, k] = val
        out["yaw_rate"][:, k] = v * np.tan(st) / WHEEL_BASE

    record(0)
    # The tracker looks 1 s ahead; past the 4 s end the reference continues at its final velocity (the batch
    # tracker tracks the remaining states -- holding the last pose instead would fabricate a hard stop).
    last_step = ref[:, -1:] - ref[:, -2:-1]
    ext = ref[:, -1:] + last_step * np.arange(1, HORIZON + 1)[None, :, None]
    ext[..., 2] = ref[:, -1:, 2]
    ref_ext = np.concatenate([ref, ext], 1)
    for k in range(N_SIM):
        window = ref_ext[:, k:k + HORIZON + 1]
        v_prof, k_prof = fit_profiles(window)
        v_ref = v_prof[:, HORIZON - 1]
        # lateral state relative to the reference pose at the current time
        rp = ref[:, k]
        dx, dy = x - rp[:, 0], y - rp[:, 1]
        lat_err = -np.sin(rp[:, 2]) * dx + np.cos(rp[:, 2]) * dy
        state = np.stack([lat_err, wrap(h - rp[:, 2]), st], -1)
        stop = (v_ref <= STOP_VELOCITY) & (v <= STOP_VELOCITY)
        a_cmd = np.where(stop, -STOP_GAIN * (v - v_ref),
                         -(HORIZON * DT * Q_LON) * (v - v_ref) / ((HORIZON * DT) ** 2 * Q_LON + R_LON))
        v_pred = v[:, None] + a_cmd[:, None] * DT * np.arange(HORIZON)[None]
        rate_cmd = np.where(stop, 0.0, _lateral_gain(v_pred, k_prof, state))
        # bicycle: low-pass the commands, then forward Euler
        new_acc = DT / (DT + ACCEL_TAU) * (a_cmd - acc) + acc
        ideal_st = st + rate_cmd * DT
        new_st = DT / (DT + STEER_TAU) * (ideal_st - st) + st
        rate = (new_st - st) / DT
        x = x + v * np.cos(h) * DT
        y = y + v * np.sin(h) * DT
        h = h + v * np.tan(st) / WHEEL_BASE * DT
        v = v + new_acc * DT
        st = np.clip(st + rate * DT, -MAX_STEER, MAX_STEER)
        acc = new_acc
        record(k + 1)
    return SimStates(**out)
