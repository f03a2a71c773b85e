"""ego_is_comfortable: each bound just inside and just outside, short series, running values."""

import numpy as np
import pytest
from scipy.signal import savgol_filter
from test_metrics_helpers import DT, episode, ego_from_xy, prefix, times

from asscg.adapters.nuplan_like.metrics import ego_is_comfortable, filtered_comfort_signals


def _ego_with(n, lon_acc=None, lat_acc=None, heading=None, speed=5.0):
    """An ego whose ego-frame acceleration / heading follow the given series (kinematics not integrated:
    comfort reads only these signals)."""
    h = np.zeros(n) if heading is None else heading
    lon = np.zeros(n) if lon_acc is None else lon_acc
    lat = np.zeros(n) if lat_acc is None else lat_acc
    c, s = np.cos(h), np.sin(h)
    acc = np.stack([c * lon - s * lat, s * lon + c * lat], -1)
    x = speed * times(n)
    yaw_rate = np.gradient(h, DT) if n > 1 else np.zeros(n)
    return ego_from_xy(x, np.zeros(n), heading=h, vel=(speed, 0.0), acc=acc, yaw_rate=yaw_rate)


def _checks(ego):
    return ego_is_comfortable(episode(ego)).details["checks"]


@pytest.mark.parametrize("a, ok", [(2.3, True), (2.5, False), (-4.0, True), (-4.1, False)])
def test_lon_acceleration(a, ok):
    checks = _checks(_ego_with(30, lon_acc=np.full(30, a)))
    assert checks["lon_acceleration"] is ok
    assert checks["lon_jerk"] and checks["jerk"]


@pytest.mark.parametrize("a, ok", [(4.8, True), (5.0, False), (-5.0, False)])
def test_lat_acceleration(a, ok):
    assert _checks(_ego_with(30, lat_acc=np.full(30, a)))["lat_acceleration"] is ok


@pytest.mark.parametrize("j, ok", [(4.05, True), (4.2, False)])
def test_lon_jerk(j, ok):
    # a 3 s ramp between two constant stretches: away from the series ends the devkit filters are exact
    n = 60
    lon = -4.0 + j * np.clip(times(n) - 1.5, 0.0, 3.0)
    checks = _checks(_ego_with(n, lon_acc=lon))
    assert checks["lon_jerk"] is ok
    assert checks["jerk"]


def test_even_acceleration_window_shifts_half_a_sample():
    # scipy fits an even window about its half-sample centre in the interior but not at the "interp" edges, so
    # a constant-jerk ramp that reaches the series ends gets 0.05 s steps: its filtered jerk exceeds the true one
    n = 12
    f = filtered_comfort_signals(episode(_ego_with(n, lon_acc=-3.5 + 4.0 * times(n))))
    np.testing.assert_allclose(np.diff(f["lon_acceleration"])[[2, 3, 4]], [0.4, 0.6, 0.4], atol=1e-7)
    assert f["lon_jerk"].max() > 4.13


@pytest.mark.parametrize("j, ok", [(8.2, True), (8.5, False)])
def test_jerk_magnitude(j, ok):
    n = 6
    checks = _checks(_ego_with(n, lat_acc=0.2 + j * times(n)))
    assert checks["jerk"] is ok
    assert checks["lat_acceleration"] and checks["lon_jerk"]


@pytest.mark.parametrize("w, ok", [(0.94, True), (0.96, False)])
def test_yaw_rate(w, ok):
    n = 30
    checks = _checks(_ego_with(n, heading=w * times(n), lat_acc=np.full(n, 5.0 * w), speed=5.0))
    assert checks["yaw_rate"] is ok
    assert checks["yaw_acceleration"] and checks["lat_acceleration"]


@pytest.mark.parametrize("alpha, ok", [(1.9, True), (2.0, False)])
def test_yaw_acceleration(alpha, ok):
    n = 10
    t = times(n)
    checks = _checks(_ego_with(n, heading=-0.9 * t + 0.5 * alpha * t**2))
    assert checks["yaw_acceleration"] is ok
    assert checks["yaw_rate"]


def test_heading_wraparound_is_unwrapped():
    n = 30
    h = np.angle(np.exp(1j * (np.pi - 0.5 + 0.3 * times(n))))  # crosses +pi -> -pi
    assert _checks(_ego_with(n, heading=h))["yaw_rate"]


def test_filters_match_the_devkit_calls():
    n = 40
    rng = np.random.default_rng(1)
    lon = np.cumsum(rng.normal(0, 0.1, n))
    h = np.cumsum(rng.normal(0, 0.01, n))
    f = filtered_comfort_signals(episode(_ego_with(n, lon_acc=lon, heading=h)))
    acc = savgol_filter(lon, polyorder=2, window_length=8)  # extract_ego_acceleration
    np.testing.assert_allclose(f["lon_acceleration"], np.round(acc, 8), atol=1e-9)
    jerk = savgol_filter(np.round(acc, 8), polyorder=2, window_length=15, deriv=1, delta=DT)  # extract_ego_jerk
    np.testing.assert_allclose(f["lon_jerk"], np.round(jerk, 8), atol=1e-6)
    yaw = savgol_filter(h, polyorder=2, window_length=5, deriv=1, delta=DT)  # window 5: the devkit's default
    np.testing.assert_allclose(f["yaw_rate"], np.round(yaw, 8), atol=1e-9)


def test_short_series_pass():
    for n in (1, 2, 3):
        res = ego_is_comfortable(episode(_ego_with(n, lon_acc=np.full(n, 1.0))))
        assert res.score == 1.0 and res.per_frame.shape == (n,)


def test_running_values_equal_prefix_evaluation():
    n = 150
    t = times(n)
    lon = 1.5 * np.sin(0.8 * t) + np.where((t > 9.0) & (t < 9.6), 1.5, 0.0)  # a jerky bump late in the episode
    ego = _ego_with(n, lon_acc=lon, heading=0.3 * np.sin(0.5 * t))
    st = episode(ego)
    res = ego_is_comfortable(st)
    bounds = {"lon_acceleration": (-4.05, 2.40), "lat_acceleration": (-4.89, 4.89), "jerk": (-8.37, 8.37),
              "lon_jerk": (-4.13, 4.13), "yaw_rate": (-0.95, 0.95), "yaw_acceleration": (-1.93, 1.93)}

    def prefix_score(k):
        f = filtered_comfort_signals(prefix(st, k))
        return float(all(v is None or ((v > bounds[name][0]) & (v < bounds[name][1])).all() for name, v in f.items()))

    brute = np.array([prefix_score(k + 1) for k in range(n)])
    np.testing.assert_array_equal(res.per_frame, brute)
    assert res.per_frame[0] == 1.0 and res.per_frame[-1] == res.score == 0.0
