"""Parachute performance: synthetic signals with known answers, and a simulated drop's truth."""

import math

import numpy as np
import pandas as pd
import pytest

from pdpas_jax import Imu, simulate_drop
from pdpas_jax._estimation.events import G0, Events, detect_events
from pdpas_jax.app._performance import (
    butter_lowpass_sos,
    filtered_specific_force,
    isa_density,
    opening_from_record,
    opening_metrics,
    parachute_performance,
    sosfiltfilt,
    swing_angle_deg,
)

RATE_HZ = 200.0


def test_isa_density_standard_values():
    # ICAO standard atmosphere table (geopotential heights)
    rho = isa_density([0.0, 1000.0, 5000.0, 11000.0, 15000.0])
    np.testing.assert_allclose(rho, [1.2250, 1.1117, 0.7364, 0.3639, 0.1937], rtol=5e-4)


def test_opening_filter_rejects_vibration():
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    peak = 4.0
    pulse = 1.0 + (peak - 1.0) * np.exp(-0.5 * ((t - 5.0) / 0.25) ** 2)  # g
    rng = np.random.default_rng(0)
    f_b = np.zeros((t.size, 3))
    f_b[:, 2] = -pulse * G0
    f_b[:, 0] = 1.0 * G0 * np.sin(2 * math.pi * 50.0 * t)  # 1 g of 50 Hz structural vibration
    f_b += rng.normal(0.0, 0.2 * G0, f_b.shape)
    raw = np.linalg.norm(f_b, axis=1) / G0
    filt = filtered_specific_force(t, f_b)
    assert raw.max() > 1.1 * peak  # the raw record overstates the peak
    assert abs(filt.max() / peak - 1.0) < 0.02
    assert abs(t[np.argmax(filt)] - 5.0) < 0.02  # zero phase: no delay


@pytest.mark.parametrize("order, fs", [(4, 200.0), (4, 1000.0), (3, 100.0)])
def test_opening_filter_equals_scipy(order, fs):
    # the NumPy Butterworth + zero-phase filter (no scipy.signal import in `pdpas process`)
    signal = pytest.importorskip("scipy.signal")
    rng = np.random.default_rng(3)
    x = rng.normal(size=(3000, 3)) + np.linspace(0.0, 30.0, 3000)[:, None]
    ref = signal.sosfiltfilt(signal.butter(order, 10.0, fs=fs, output="sos"), x, axis=0)
    got = sosfiltfilt(butter_lowpass_sos(order, 10.0, fs), x)
    assert np.abs(got - ref).max() < 1e-12 * np.abs(ref).max()
    with pytest.raises(ValueError, match="more than"):
        sosfiltfilt(butter_lowpass_sos(order, 10.0, fs), x[:10])



@pytest.mark.parametrize("fs, settle_s", [(200.0, 6.0), (100.0, 35.0), (500.0, 2.0)])
def test_opening_on_its_span_equals_the_whole_record(fs, settle_s):
    # a long record filtered only around the opening, the span growing until the return to
    # 1 g (settle_s after the peak: inside the first span, or past it) lies inside
    t = np.arange(0.0, 150.0, 1.0 / fs)
    exit_t, peak_t = 30.0, 33.0
    g = np.where(t < exit_t, 1.0, 0.2) + 3.5 * np.exp(-0.5 * ((t - peak_t) / 0.3) ** 2)
    g = np.where(t > peak_t, np.maximum(g, 1.0 + 0.5 * (t < peak_t + settle_s)), g)
    f_b = np.random.default_rng(5).normal(0.0, 0.3 * G0, (t.size, 3))
    f_b[:, 2] -= g * G0
    whole = opening_metrics(t, filtered_specific_force(t, f_b), exit_t)
    span = opening_from_record(t, f_b, exit_t)
    assert whole["inflated_t"] - peak_t == pytest.approx(settle_s, abs=0.5)
    assert span.keys() == whole.keys()
    for k, v in whole.items():
        assert span[k] == pytest.approx(v, rel=1e-14, abs=1e-14), k

def _hanging(t, roll_deg, pitch_deg, yaw_deg, f_b_up):
    traj = pd.DataFrame({"t": t, "roll_deg": roll_deg, "pitch_deg": pitch_deg, "yaw_deg": yaw_deg})
    return traj, f_b_up


def test_swing_planar_conical_and_rigging_offset():
    t = np.arange(0.0, 40.0, 0.01)
    amp = 12.0
    w = 2 * math.pi / 4.0
    up_b = np.array([0.0, 0.0, -1.0])
    planar = swing_angle_deg(
        pd.DataFrame({"roll_deg": 0 * t, "pitch_deg": amp * np.sin(w * t), "yaw_deg": 30 + 0 * t}),
        up_b,
    )
    assert abs(np.percentile(planar, 95) - amp) < 0.05 * amp
    # a conical swing: the tilt holds its amplitude while its azimuth turns
    a = math.radians(amp)
    roll = np.degrees(np.arcsin(np.sin(a) * np.sin(w * t)))
    pitch = np.degrees(np.arctan(np.tan(a) * np.cos(w * t)))
    conical = swing_angle_deg(
        pd.DataFrame({"roll_deg": roll, "pitch_deg": pitch, "yaw_deg": 0 * t}), up_b
    )
    np.testing.assert_allclose(conical, amp, atol=0.6)
    # an IMU mounted 10 deg off the suspension axis: a plumb load swings 0 deg
    off = math.radians(10.0)
    u_b = np.array([0.0, -math.sin(off), -math.cos(off)])  # up, in the tilted IMU's axes
    plumb = swing_angle_deg(
        pd.DataFrame({"roll_deg": [10.0], "pitch_deg": [0.0], "yaw_deg": [0.0]}), u_b
    )
    assert plumb[0] < 1e-6


def _synthetic_drop():
    """Exit at 2 s, opening peak 4 g at 5 s, 6 m/s steady descent gliding N 8, E 6 m/s, a 10 deg
    planar swing, impact at 40 s."""
    t = np.arange(0.0, 45.0, 1.0 / RATE_HZ)
    g = np.ones_like(t)
    g[(t > 2.0) & (t < 4.0)] = 0.3
    g += 3.7 * np.exp(-0.5 * ((t - 5.0) / 0.3) ** 2) * (t > 4.0)
    g[t >= 40.0] = 3.0
    vd = np.where(t < 7.0, 6.0 + 10.0 * np.exp(-((t - 7.0) ** 2)), 6.0)
    vd[t >= 40.0] = 0.0
    h = 500.0 - np.cumsum(vd) / RATE_HZ
    pitch = np.where(t > 6.0, 10.0 * np.sin(2 * math.pi * t / 4.0), 0.0)
    traj = pd.DataFrame(
        {
            "t": t,
            "lat_deg": 32.8,
            "lon_deg": -114.4,
            "h_m": h,
            "n": 0.0,
            "e": 0.0,
            "d": -(h - 100.0),
            "vn": 8.0,
            "ve": 6.0,
            "vd": vd,
            "roll_deg": 0.0,
            "pitch_deg": pitch,
            "yaw_deg": 90.0,
        }
    )
    dv = np.zeros((t.size, 3))
    dv[:, 2] = -g * G0 / RATE_HZ
    imu = Imu(t, np.zeros((t.size, 3)), dv)
    events = Events(0.0, 2.0, 5.0, 4.0, None, None, 40.0, float(t[-1]))
    return traj, imu, events


def test_performance_synthetic():
    traj, imu, events = _synthetic_drop()
    p = parachute_performance(traj, imu, events, epoch=1000.0)
    assert p["exit_t"] == 1002.0
    assert abs(p["opening_shock_t"] - 1005.0) < 0.01
    assert abs(p["opening_peak_g"] - 4.7) < 0.05
    assert abs(p["steady_descent_rate_m_s"] - 6.0) < 1e-9
    assert 6.0 < p["steady_descent_start_t"] - 1000.0 < 9.0
    assert p["glide_ratio"] == pytest.approx(10.0 / 6.0)
    assert p["ground_track_deg"] == pytest.approx(math.degrees(math.atan2(6.0, 8.0)))
    assert p["heading_deg"] == pytest.approx(90.0)
    assert abs(p["oscillation_amplitude_deg"] - 10.0) < 0.3
    h = traj["h_m"].to_numpy()[
        (traj.t >= p["steady_descent_start_t"] - 1000)
        & (traj.t <= p["steady_descent_end_t"] - 1000)
    ]
    expect = np.mean(6.0 * np.sqrt(isa_density(h) / 1.225))
    assert p["steady_descent_rate_sea_level_m_s"] == pytest.approx(expect, rel=1e-5)
    assert p["steady_descent_rate_sea_level_m_s"] < 6.0  # thinner air aloft: slower at sea level
    assert p["impact_t"] == 1040.0
    # the trajectory's vd steps to 0 at impact: the sample at impact is already at rest
    assert p["impact_speed_m_s"] == pytest.approx(10.0)
    for k in (
        "exit_t",
        "opening_shock_t",
        "opening_peak_g",
        "inflation_time_s",
        "steady_descent_rate_m_s",
        "steady_descent_rate_sea_level_m_s",
        "oscillation_amplitude_deg",
        "impact_speed_m_s",
    ):
        assert p[k] is not None, k


@pytest.fixture(scope="module")
def sim():
    return simulate_drop("cds", "tactical", seed=5, duration="short")


def test_performance_against_simulated_truth(sim):
    drop, truth = sim.drop, sim.truth
    t, _, dv = drop.imu_arrays()
    events = detect_events(
        t,
        dv,
        drop.gps["t"].to_numpy(),
        drop.settings.first_motion,
        dtheta_b=drop.imu_arrays()[1],
    )
    traj = drop.truth  # the true trajectory: what is tested here is the measurement
    p = parachute_performance(traj, drop, events)
    assert abs(p["opening_peak_g"] / truth["opening_peak_g"] - 1.0) < 0.03
    assert abs(p["opening_onset_t"] - truth["t_line_stretch"]) < 0.3
    assert abs(p["inflation_time_s"] - truth["fill_time_s"]) < 0.2 * truth["fill_time_s"]
    span = (traj.t >= truth["t_full_open"]) & (traj.t <= truth["t_impact"] - 1.0)
    assert abs(p["steady_descent_rate_m_s"] - traj.vd[span].mean()) < 0.1
    assert abs(p["exit_t"] - truth["t_exit"]) < 0.1
    v_impact = [np.interp(truth["t_impact"], traj.t, traj[c]) for c in ("vn", "ve", "vd")]
    assert abs(p["impact_speed_m_s"] - np.linalg.norm(v_impact)) < 0.3
    assert 2.0 < p["oscillation_amplitude_deg"] < 40.0
