"""ego_is_comfortable (devkit ``ego_is_comfortable.py`` over six within-bound metrics, ``state_extractors.py``).

The six checks, each ``min < value < max`` (strict) at every frame of the ego's driven history:

=================  ==========================================================================  ==============
check              signal and filter (devkit)                                                  bounds
=================  ==========================================================================  ==============
lon_acceleration   ego-frame centre acceleration x, Savitzky-Golay window min(8, N), poly 2     (-4.05, 2.40)
lat_acceleration   ego-frame centre acceleration y, same filter                                (-4.89, 4.89)
jerk               SG derivative (window min(15, N), poly 2) of the filtered |acceleration|    (-8.37, 8.37)
lon_jerk           same, of the filtered lon acceleration                                      (-4.13, 4.13)
yaw_rate           SG 1st derivative of the unwrapped heading, window 5 (see below), poly 2    (-0.95, 0.95)
yaw_acceleration   SG 2nd derivative of the unwrapped heading, window 5, poly 3                (-1.93, 1.93)
=================  ==========================================================================  ==============

Filtering exactly as the devkit calls scipy: ``savgol_filter`` with its default ``mode="interp"``;
derivatives use ``delta = mean dt``; results rounded to 8 decimals, and the jerk checks differentiate the
filtered acceleration *after* it has been rounded to 8 decimals (``extract_ego_jerk`` calls
``extract_ego_acceleration``, which rounds, then rounds its own derivative).

Inputs, as the world hands them (the devkit's kinematic bicycle, :mod:`..world.ego`): the ego-frame centre
acceleration is (a + r (omega^2 + alpha), 0) [m/s^2] (a the rear-axle acceleration, r the rear axle to centre
distance [m], omega [rad/s] and alpha [rad/s^2] the yaw rate and acceleration), so the closed-loop
``lat_acceleration`` check sees 0 at every frame, as the devkit's does.

- The acceleration window 8 is even. Current scipy (>= 1.?, as installed) accepts even windows and fits each
  window about its half-sample centre (``pos = 3.5``), i.e. a half-sample time shift; we call scipy exactly as
  the devkit does and so inherit that behaviour (older scipy raised for even windows, which would have made the
  devkit fail on every scenario, so the devkit ran on a version that accepts them).
- Yaw rate and yaw acceleration: ``extract_ego_yaw_rate`` takes ``window_length=15`` but does not pass it on, so
  the devkit's ``approximate_derivatives`` default window 5 applies (a devkit bug we reproduce).
- Short series: a check whose filter cannot run (N < 3, or N < 4 for the poly-3 yaw acceleration; the devkit
  would raise) is treated as passed.
- |acceleration|: the devkit differentiates ``dynamic_car_state.acceleration`` (rear-axle acceleration
  magnitude, |a| under its bicycle); we use the centre acceleration magnitude |a + r (omega^2 + alpha)| (the
  states carry no rear-axle acceleration), which differs by the r-terms.

Running values: every filter here is linear, so each stage's output for the prefix 0..t is a fixed matrix times
its (rounded) input. The matrices are computed once per (length, window, order) and cached; for long prefixes
only the last frames differ from the full-series result, so those are recomputed from the last ``_TAIL``
samples.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from ..world.lanemap import LaneMap
from ..world.states import EpisodeStates
from .common import MetricResult, timestamps_us

BOUNDS = {
    "lon_acceleration": (-4.05, 2.40),  # [m/s^2]
    "lat_acceleration": (-4.89, 4.89),  # [m/s^2]
    "jerk": (-8.37, 8.37),  # [m/s^3]
    "lon_jerk": (-4.13, 4.13),  # [m/s^3]
    "yaw_rate": (-0.95, 0.95),  # [rad/s]
    "yaw_acceleration": (-1.93, 1.93),  # [rad/s^2]
}
ACCEL_WINDOW, ACCEL_POLY = 8, 2
JERK_WINDOW, JERK_POLY = 15, 2
YAW_WINDOW = 5  # devkit approximate_derivatives default (window_length=15 is not passed on)
_TAIL = 64  # prefix frames recomputed exactly; the rest of a prefix equals the full-series result
_SETTLED = 24  # a filtered value this many frames before the end of a series no longer depends on the end


@lru_cache(maxsize=512)
def _sg(n: int, window: int, poly: int, deriv: int) -> np.ndarray | None:
    """[n, n] matrix of ``savgol_filter(x, min(window, n), poly, deriv, delta=1)``; None if it cannot run."""
    w = min(window, n)
    if poly >= w:
        return None
    out = savgol_filter(np.eye(n), w, poly, deriv=deriv, axis=0)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=512)
def _pipeline(name: str, n: int) -> tuple[tuple[np.ndarray, ...] | None, int]:
    """(stages, derivative order) of check ``name`` for a series of length n; None if a filter cannot run.

    Each stage is an [n, n] matrix at delta = 1, and each stage's output is rounded to 8 decimals before the next
    one reads it, as the devkit does: ``extract_ego_jerk`` differentiates the *rounded* output of
    ``extract_ego_acceleration``. The derivative order scales the last stage by 1 / dt^order.
    """
    if name in ("lon_acceleration", "lat_acceleration"):
        acc = _sg(n, ACCEL_WINDOW, ACCEL_POLY, 0)
        return (None if acc is None else (acc,)), 0
    if name in ("jerk", "lon_jerk"):
        acc, der = _sg(n, ACCEL_WINDOW, ACCEL_POLY, 0), _sg(n, JERK_WINDOW, JERK_POLY, 1)
        return (None if acc is None or der is None else (acc, der)), 1
    if name == "yaw_rate":
        yaw = _sg(n, YAW_WINDOW, 2, 1)
        return (None if yaw is None else (yaw,)), 1
    yaw = _sg(n, YAW_WINDOW, 3, 2)
    return (None if yaw is None else (yaw,)), 2


def _filter(stages: tuple[np.ndarray, ...], x: np.ndarray, scale) -> np.ndarray:
    """The stages applied to ``x`` [n] with the devkit's rounding after each; the last stage divided by ``scale``
    (dt^order). Intermediate stages are derivative-free, so only the last one depends on dt."""
    y = x
    for mat in stages[:-1]:
        y = np.round(mat @ y, 8)
    return np.round(stages[-1] @ y / scale, 8)


def comfort_signals(states: EpisodeStates) -> dict[str, np.ndarray]:
    """The six raw (unfiltered) input series [T]: lon/lat acceleration, |a| (jerk), lon acceleration (lon jerk),
    unwrapped heading (yaw rate, yaw acceleration)."""
    ego = states.ego
    lon, lat = ego.lon_lat_acceleration
    heading = np.unwrap(ego.heading)  # devkit phase_unwrap
    return {"lon_acceleration": lon, "lat_acceleration": lat, "jerk": np.linalg.norm(ego.acceleration_xy, axis=1),
            "lon_jerk": lon, "yaw_rate": heading, "yaw_acceleration": heading}


def filtered_comfort_signals(states: EpisodeStates) -> dict[str, np.ndarray | None]:
    """The six filtered series [T] the bounds are checked on (None where the filter cannot run)."""
    raw = comfort_signals(states)
    ts = timestamps_us(states)
    dt = float(np.mean(np.diff(ts))) * 1e-6 if len(ts) > 1 else 1.0
    out = {}
    for name, x in raw.items():
        stages, order = _pipeline(name, len(x))
        out[name] = None if stages is None else _filter(stages, x, dt**order)
    return out


def _within(values: np.ndarray, name: str) -> np.ndarray:
    lo, hi = BOUNDS[name]
    return (values > lo) & (values < hi)


@lru_cache(maxsize=64)
def _head_stack(name: str, size: int) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """(per stage, [size, size, size] matrices of prefixes n = 1..size zero-padded; [size] bool: the filters can
    run)."""
    n_stages = 2 if name in ("jerk", "lon_jerk") else 1
    stacks, valid = [np.zeros((size, size, size)) for _ in range(n_stages)], np.zeros(size, dtype=bool)
    for n in range(1, size + 1):
        stages = _pipeline(name, n)[0]
        if stages is not None:
            for stack, mat in zip(stacks, stages):
                stack[n - 1, :n, :n] = mat
            valid[n - 1] = True
    for stack in stacks:
        stack.setflags(write=False)
    return tuple(stacks), valid


def _running_ok(name: str, x: np.ndarray, dt_prefix: np.ndarray) -> np.ndarray:
    """[T] bool: check ``name`` passes on the prefix 0..t."""
    n_total = len(x)
    order = _pipeline(name, 1)[1]
    head = min(n_total, _TAIL)
    stacks, valid = _head_stack(name, head)
    values = np.broadcast_to(x[:head], (head, head))  # [prefix, frame]; each prefix's stack zeroes the rest
    for stack in stacks[:-1]:
        values = np.round(np.einsum("pij,pj->pi", stack, values), 8)
    values = np.round(np.einsum("pij,pj->pi", stacks[-1], values) / dt_prefix[:head, None] ** order, 8)
    rows = np.arange(head)[None, :] < np.arange(1, head + 1)[:, None]
    ok = np.ones(n_total, dtype=bool)
    ok[:head] = (_within(values, name) | ~rows).all(axis=1) | ~valid
    if n_total > _TAIL:
        stages = _pipeline(name, _TAIL)[0]
        windows = np.lib.stride_tricks.sliding_window_view(x, _TAIL)[1:]  # prefixes n = _TAIL+1 .. T
        for mat in stages[:-1]:
            windows = np.round(windows @ mat.T, 8)
        last = stages[-1][_TAIL - _SETTLED:]  # the last rows of a window's filtered values
        scale = dt_prefix[_TAIL:] ** order
        tail_ok = _within(np.round(windows @ last.T / scale[:, None], 8), name).all(axis=1)
        full = x
        full_stages = _pipeline(name, n_total)[0]
        for mat in full_stages[:-1]:
            full = np.round(mat @ full, 8)
        full = full_stages[-1] @ full
        # the settled head of each prefix is the full series' filtered value (with that prefix's delta)
        settled = _within(np.round(full[None, :] / scale[:, None], 8), name)
        mask = np.arange(n_total)[None, :] < (np.arange(_TAIL + 1, n_total + 1) - _SETTLED)[:, None]
        ok[_TAIL:] = tail_ok & (settled | ~mask).all(axis=1)
    return ok


def ego_is_comfortable(states: EpisodeStates, lane_map: LaneMap | None = None) -> MetricResult:
    """1 if all six checks pass over the whole episode, else 0.

    Details: ``checks`` {name: bool}, ``filtered`` {name: [T] filtered series or None}.
    """
    raw = comfort_signals(states)
    ts = timestamps_us(states)
    n_total = len(ts)
    steps = np.diff(ts).astype(float) * 1e-6
    dt_prefix = np.concatenate([[1.0], np.cumsum(steps) / np.arange(1, n_total)]) if n_total > 1 else np.ones(1)
    filtered = filtered_comfort_signals(states)
    checks = {name: bool(v is None or _within(v, name).all()) for name, v in filtered.items()}
    per_frame = np.ones(n_total)
    for name, x in raw.items():
        per_frame *= _running_ok(name, x, dt_prefix)
    return MetricResult(float(all(checks.values())), per_frame, {"checks": checks, "filtered": filtered})
