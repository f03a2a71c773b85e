"""The ego: a rear-axle kinematic bicycle inside highway-env, driven by a two-stage trajectory tracker.

As in nuPlan's ``two_stage_controller``: every frame (10 Hz) the tracker turns the planner's trajectory into an
acceleration and a steering angle (LQR on lateral/heading error with curvature feed-forward; a PI speed loop with
acceleration feed-forward), and the bicycle model propagates them over the simulator's sub-steps.

The ego is a ``highway_env`` :class:`Vehicle` in ``road.vehicles``, so IDM/MOBIL traffic sees and reacts to it.
Traps handled here (``reference/highway_env.md`` §2): speed is clamped to [0, max] (no reversing through
``MIN_SPEED = -40``), the acceleration and steering are bounded, and collision impacts do not teleport the ego
(nuPlan keeps the ego on its controller after a collision; the metrics score the collision).

Two accelerations of the box centre are recorded (world-frame vectors [m/s^2]; d = (cos h, sin h) the heading,
n = (-sin h, cos h) its left normal, a [m/s^2] the rear-axle acceleration over the last propagation step,
v [m/s] the speed, omega [rad/s] the yaw rate, alpha [rad/s^2] the yaw acceleration, r [m] the rear axle to
centre distance):

- :meth:`EgoVehicle.rigid_center_acceleration` = a d + v omega n (longitudinal plus centripetal; the
  ``r``-terms of a rigid body left out). Planner observations carry it (and so do the ``navsim_like`` scenes
  built from this world), unchanged by the convention below.
- :meth:`EgoVehicle.center_acceleration` = (a + r (omega^2 + alpha)) d: nuPlan's convention, what the metrics
  read. The devkit's kinematic bicycle (``simulation/controller/motion_model/kinematic_bicycle.py``) sets the
  rear-axle acceleration to (a, 0) in the ego frame (lateral velocity and acceleration are 0 by the model's
  assumption), and ``DynamicCarState.center_acceleration_2d`` (``common/actor_state/dynamic_car_state.py``,
  ``get_acceleration_shifted``) shifts it to the centre by adding the displacement (r, 0) times
  (omega^2 + alpha), where alpha = (omega_next - omega_prev) / dt over the propagation step. Its closed-loop
  lateral acceleration is therefore exactly 0, and the longitudinal one carries r (omega^2 + alpha).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from highway_env.vehicle.kinematics import Vehicle

from .trajectory import Trajectory


@dataclass(frozen=True)
class EgoParams:
    """Ego geometry and actuation limits (a Chrysler Pacifica, nuPlan's ego, rounded).

    Attributes:
        length, width: box size [m].
        wheelbase: rear-to-front axle distance [m].
        rear_axle_to_center: rear axle to box centre along the heading [m].
        max_steer: steering angle bound [rad].
        max_steer_rate: steering rate bound [rad/s].
        max_yaw_accel: bound on the yaw acceleration the steering rate may cause, v * rate / wheelbase
            [rad/s^2] (a speed-dependent steering-rate limit, as a real steering column at speed).
        steer_tau: first-order lag of the steering actuator [s] (nuPlan's bicycle model also lags its inputs).
        accel_min, accel_max: acceleration bounds [m/s^2].
        max_speed: speed bound [m/s].
    """

    length: float = 5.176
    width: float = 2.297
    wheelbase: float = 3.089
    rear_axle_to_center: float = 1.461
    max_steer: float = 0.6
    max_steer_rate: float = 1.2
    max_yaw_accel: float = 1.2
    steer_tau: float = 0.2
    accel_min: float = -7.0
    accel_max: float = 4.0
    max_speed: float = 40.0


class EgoVehicle(Vehicle):
    """Rear-axle kinematic bicycle. ``position`` (highway-env's box centre) is derived from the rear axle."""

    kind = "vehicle"

    def __init__(self, road, rear_xy, heading: float, speed: float, params: EgoParams = EgoParams()):
        self.params = params
        rear_xy = np.asarray(rear_xy, dtype=np.float64)
        center = rear_xy + params.rear_axle_to_center * np.array([np.cos(heading), np.sin(heading)])
        super().__init__(road, center, heading, max(0.0, float(speed)))
        self.LENGTH = params.length
        self.WIDTH = params.width
        self.diagonal = float(np.hypot(self.LENGTH, self.WIDTH))
        self.rear_xy = rear_xy.copy()
        self.steering = 0.0
        self.accel = 0.0
        self.yaw_rate = 0.0
        self.yaw_accel = 0.0  # [rad/s^2] (yaw_rate - previous yaw_rate) / dt over the last propagation step
        self.accel_actual = 0.0
        self.target_speed = float(speed)  # read by MOBIL when it predicts the ego's reaction
        self.agent_id = "ego"

    def command(self, accel: float, steering: float, dt: float) -> None:
        """Set the command held over the next frame's sub-steps (clipped to the actuation limits)."""
        p = self.params
        self.accel = float(min(max(accel, p.accel_min), p.accel_max))  # np.clip of scalars, as min/max
        rate = min(p.max_steer_rate, p.max_yaw_accel * p.wheelbase / max(self.speed, 1e-3))
        d_max = rate * dt
        target = self.steering + (float(steering) - self.steering) * min(1.0, dt / max(p.steer_tau, 1e-6))
        steer = float(min(max(target, self.steering - d_max), self.steering + d_max))
        self.steering = float(min(max(steer, -p.max_steer), p.max_steer))

    def act(self, action=None) -> None:
        """Commands come from :meth:`command`; highway-env's ``road.act()`` must not overwrite them."""

    def step(self, dt: float) -> None:
        p = self.params
        v0 = self.speed
        v1 = float(min(max(v0 + self.accel * dt, 0.0), p.max_speed))
        v_mid = 0.5 * (v0 + v1)
        yaw_rate_prev = self.yaw_rate
        self.yaw_rate = v_mid * np.tan(self.steering) / p.wheelbase
        self.yaw_accel = (self.yaw_rate - yaw_rate_prev) / dt
        h_mid = self.heading + 0.5 * self.yaw_rate * dt
        self.rear_xy = self.rear_xy + v_mid * dt * np.array([np.cos(h_mid), np.sin(h_mid)])
        self.heading = float(self.heading + self.yaw_rate * dt)
        self.speed = v1
        self.accel_actual = (v1 - v0) / dt
        self.position = self.rear_xy + p.rear_axle_to_center * np.array([np.cos(self.heading), np.sin(self.heading)])
        self.impact = None  # no teleport on collision; the metrics score it
        self.crashed = False
        self.on_state_update()

    # -- recorded quantities -------------------------------------------------------------------------------------
    def center_velocity(self) -> np.ndarray:
        d = np.array([np.cos(self.heading), np.sin(self.heading)])
        n = np.array([-d[1], d[0]])
        return self.speed * d + self.yaw_rate * self.params.rear_axle_to_center * n

    def center_acceleration(self) -> np.ndarray:
        """[2] centre acceleration as nuPlan's kinematic bicycle reports it (what the metrics read) [m/s^2]:
        rear-axle acceleration (a, 0) shifted by r (omega^2 + alpha) along the heading; lateral part 0."""
        d = np.array([np.cos(self.heading), np.sin(self.heading)])
        r = self.params.rear_axle_to_center
        return (self.accel_actual + r * (self.yaw_rate**2 + self.yaw_accel)) * d

    def rigid_center_acceleration(self) -> np.ndarray:
        """[2] a d + v omega n [m/s^2]: longitudinal plus centripetal acceleration (planner observations)."""
        d = np.array([np.cos(self.heading), np.sin(self.heading)])
        n = np.array([-d[1], d[0]])
        return self.accel_actual * d + self.speed * self.yaw_rate * n


@lru_cache(maxsize=512)
def _lqr_gain(speed_bin: float, dt: float, q_lat: float, q_head: float, r: float) -> tuple[float, float]:
    """Infinite-horizon discrete LQR gain for the error model e' = A e + B (kappa - kappa_ref)."""
    import scipy.linalg

    v = max(speed_bin, 0.5)
    a = np.array([[1.0, v * dt], [0.0, 1.0]])
    b = np.array([[0.5 * v * v * dt * dt], [v * dt]])
    q = np.diag([q_lat, q_head])
    rr = np.array([[r]])
    p = scipy.linalg.solve_discrete_are(a, b, q, rr)
    k = np.linalg.solve(rr + b.T @ p @ b, b.T @ p @ a)
    return float(k[0, 0]), float(k[0, 1])


@dataclass
class TrajectoryTracker:
    """Two-stage tracker: LQR lateral (lateral + heading error, curvature feed-forward), PI longitudinal.

    Attributes:
        dt: control period [s] (the 10 Hz frame).
        horizon_s: the speed loop aims at the trajectory's speed this far ahead [s].
        ki_speed: integral gain on the current speed error [1/s^2].
        q_lat, q_head, r: LQR weights on lateral error [1/m^2], heading error [1/rad^2] and curvature [m^2].
    """

    dt: float = 0.1
    horizon_s: float = 0.5
    ki_speed: float = 0.3
    q_lat: float = 1.0
    q_head: float = 3.0
    r: float = 40.0
    _integral: float = 0.0

    def reset(self) -> None:
        self._integral = 0.0

    def control(self, ego: EgoVehicle, traj: Trajectory) -> tuple[float, float]:
        """(acceleration [m/s^2], steering [rad]) that follows ``traj`` from the ego's current state."""
        p = ego.params
        dt = self.dt
        # Longitudinal: reach the trajectory's speed 0.5 s ahead (its timed arc length), plus a small integral.
        t_ref = traj.time_s
        seg = np.linalg.norm(np.diff(traj.xy, axis=0), axis=1)
        s_nodes = np.concatenate([[0.0], np.cumsum(seg)])
        h = self.horizon_s
        s_t = np.interp(np.array([0.0, 0.1, h - 0.1, h + 0.1]), t_ref, s_nodes)
        v_ref_now = (s_t[1] - s_t[0]) / 0.1
        v_ref = (s_t[3] - s_t[2]) / 0.2
        err = v_ref_now - ego.speed
        self._integral = float(min(max(self._integral + err * dt, -1.0), 1.0))
        accel = (v_ref - ego.speed) / h + self.ki_speed * self._integral
        if v_ref < 0.05 and ego.speed < 0.3:
            accel = min(accel, -1.0)  # hold still (speed is clamped at 0)
        # Lateral: project the rear axle onto the path.
        if s_nodes[-1] < 0.5:
            return accel, 0.0
        xy = traj.xy
        keep = np.concatenate([[True], seg > 1e-6])
        xy, s_nodes_k = xy[keep], s_nodes[keep]
        heads = np.unwrap(traj.heading[keep])
        if xy.shape[0] < 2:
            return accel, 0.0
        d = xy[1:] - xy[:-1]
        l2 = np.maximum((d * d).sum(1), 1e-9)
        rel = ego.rear_xy[None, :] - xy[:-1]
        u = np.clip((rel * d).sum(1) / l2, 0.0, 1.0)
        proj = xy[:-1] + u[:, None] * d
        dist = np.linalg.norm(ego.rear_xy[None, :] - proj, axis=1)
        i = int(np.argmin(dist))
        s_proj = s_nodes_k[i] + u[i] * np.sqrt(l2[i])
        lookahead = 0.3 * max(ego.speed, 1.0) * dt
        s_q = s_proj + lookahead
        path_h = np.interp(s_q, s_nodes_k, heads)
        tangent = d[i] / np.sqrt(l2[i])
        normal = np.array([-tangent[1], tangent[0]])
        e_lat = float(np.dot(ego.rear_xy - proj[i], normal))
        e_head = float(_wrap(ego.heading - path_h))
        ds = 2.0
        h_a = np.interp(s_q - ds, s_nodes_k, heads)
        h_b = np.interp(s_q + ds, s_nodes_k, heads)
        kappa_ref = float((h_b - h_a) / (2 * ds)) if s_nodes_k[-1] > 2 * ds else 0.0
        k_lat, k_head = _lqr_gain(round(ego.speed * 2) / 2, dt, self.q_lat, self.q_head, self.r)
        kappa = kappa_ref - k_lat * e_lat - k_head * e_head
        steering = float(np.arctan(kappa * p.wheelbase))
        return float(accel), steering


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)
