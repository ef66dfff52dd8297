"""Noise models when the log gives none: Allan deviation of a motionless span, the consumer-MEMS
default, and innovation-based adaptation."""

import glob
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax._estimation.noise_id import (
    CONSUMER_MEMS_DEFAULT,
    NisAdapter,
    adapt_step,
    estimate_noise,
    find_motionless,
    innovation_scale,
    measurement_noise_scale,
)


def _shared() -> Path | None:
    for p in Path(__file__).resolve().parents:
        if (p / "shared" / "data").is_dir():
            return p / "shared" / "data"
    return None


DATA = _shared()


def _motionless(spec, seconds, seed=1):
    from pdpas_jax._sim._sensor_models import corrupt_imu

    n = int(seconds * spec.rate_hz)
    dt = 1.0 / spec.rate_hz
    lat = 0.6
    w_ie_n = 7.292115e-5 * np.array([math.cos(lat), 0.0, -math.sin(lat)])
    ideal = pj.Imu(
        t=np.arange(n) * dt,
        dtheta_b=np.tile(w_ie_n * dt, (n, 1)),
        dv_b=np.tile([0.0, 0.0, -9.80665 * dt], (n, 1)),
    )
    return corrupt_imu(ideal, spec, seed)[0]


def test_default_is_the_consumer_preset_never_tactical():
    s = CONSUMER_MEMS_DEFAULT.as_imu_settings()
    c = pj.IMU_PRESETS["consumer"]
    assert s["gyro_arw_deg_rt_h"] == pytest.approx(c.gyro_arw_deg_rt_h)
    assert s["accel_vrw_m_s_rt_h"] == pytest.approx(c.accel_vrw_m_s_rt_h)
    assert s["gyro_bias_instability_deg_h"] == pytest.approx(c.gyro_bias_instability_deg_h)
    assert s["accel_bias_instability_mg"] == pytest.approx(c.accel_bias_instability_mg)
    tac = pj.IMU_PRESETS["tactical"]
    assert s["gyro_arw_deg_rt_h"] > tac.gyro_arw_deg_rt_h
    assert s["gyro_bias_instability_deg_h"] > tac.gyro_bias_instability_deg_h


@pytest.mark.parametrize("preset", ["consumer", "tactical"])
def test_allan_of_a_simulated_motionless_span(preset):
    spec = pj.IMU_PRESETS[preset]
    imu = _motionless(spec, 150.0)
    span = find_motionless(imu)
    assert span is not None and span[1] - span[0] > 0.95 * imu.t.shape[0]
    nm = estimate_noise(imu)
    assert nm.source == "allan" and nm.white_source == "allan" and nm.bias_source == "allan"
    s = nm.as_imu_settings()
    assert s["gyro_arw_deg_rt_h"] == pytest.approx(spec.gyro_arw_deg_rt_h, rel=0.3)
    assert s["accel_vrw_m_s_rt_h"] == pytest.approx(spec.accel_vrw_m_s_rt_h, rel=0.3)
    # bias instability from 150 s is coarse: within a factor of 3
    assert spec.gyro_bias_instability_deg_h / 3 < s["gyro_bias_instability_deg_h"]
    assert s["gyro_bias_instability_deg_h"] < 3 * spec.gyro_bias_instability_deg_h


def test_short_span_keeps_white_noise_and_defaults_the_bias():
    spec = pj.IMU_PRESETS["consumer"]
    imu = _motionless(spec, 20.0)
    nm = estimate_noise(imu)
    assert nm.source == "allan+default" and nm.bias_source == "default"
    assert nm.gyro_bias_instability_rad_s == CONSUMER_MEMS_DEFAULT.gyro_bias_instability_rad_s
    assert nm.as_imu_settings()["gyro_arw_deg_rt_h"] == pytest.approx(spec.gyro_arw_deg_rt_h,
                                                                      rel=0.3)
    assert "shorter than 100 s" in nm.note


def test_no_motionless_span_gives_the_default():
    t = np.arange(0.0, 10.0, 0.01)
    w = np.column_stack([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t), 0.2 + 0 * t])  # rad/s: turning
    imu = pj.imu_from_rates(t, w, np.tile([0.0, 0.0, -9.80665], (t.size, 1)))
    assert find_motionless(imu) is None
    nm = estimate_noise(imu)
    assert nm.source == "default" and nm.span is None and "no motionless span" in nm.note


@pytest.mark.skipif(DATA is None or not (DATA / "px4-log376").is_dir(), reason="no shared data")
def test_px4_pre_take_off_span_falls_back_for_bias_instability():
    import pandas as pd

    s = pd.read_csv(glob.glob(str(DATA / "px4-log376" / "*_sensor_combined_0.csv"))[0])
    s = s.iloc[:3000]  # the first 12 s: take-off at ~3.6 s
    t = (s.timestamp.to_numpy() - s.timestamp.to_numpy()[0]) * 1e-6
    imu = pj.Imu(
        t=t,
        dtheta_b=s[[f"gyro_rad[{i}]" for i in range(3)]].to_numpy()
        * s.gyro_integral_dt.to_numpy()[:, None] * 1e-6,
        dv_b=s[[f"accelerometer_m_s2[{i}]" for i in range(3)]].to_numpy()
        * s.accelerometer_integral_dt.to_numpy()[:, None] * 1e-6,
    )
    span = find_motionless(imu)
    assert span is not None
    assert t[span[1] - 1] < 4.6  # ends around take-off
    assert 2.0 <= t[span[1] - 1] - t[span[0]] <= 4.6
    nm = estimate_noise(imu)
    assert nm.source == "allan+default" and nm.bias_source == "default"
    assert "shorter than 100 s" in nm.note
    got = nm.as_imu_settings()
    # a consumer part at rest: white noise of the consumer order, far above tactical
    assert 0.1 < got["gyro_arw_deg_rt_h"] < 3.0
    assert 0.03 < got["accel_vrw_m_s_rt_h"] < 1.0


def test_innovation_scale_detects_underestimated_noise():
    rng = np.random.default_rng(0)
    n = 2000
    dof = np.where(np.arange(n) % 10 == 0, 2.0, 0.0)  # a 2-row update every 10 steps
    nis_ok = dof * 0 + np.where(dof > 0, rng.chisquare(2, n), 0.0)
    nis_bad = 4.0 * nis_ok  # innovations twice the predicted sigma
    ok = np.asarray(innovation_scale(nis_ok, dof, window=500))
    bad = np.asarray(innovation_scale(nis_bad, dof, window=500))
    assert np.mean(ok[500:] == 1.0) > 0.9
    assert np.all(ok >= 1.0)
    assert np.median(bad[500:]) == pytest.approx(4.0, rel=0.25)

    def run(nis):
        def step(st, x):
            return adapt_step(st, x[0], x[1])

        xs = jnp.stack([jnp.asarray(nis[:1000]), jnp.asarray(dof[:1000])], axis=1)
        return np.asarray(jax.lax.scan(step, NisAdapter.init(), xs)[1])

    assert np.median(run(nis_bad)[500:]) == pytest.approx(4.0, rel=0.3)
    assert np.median(run(nis_ok)[500:]) == 1.0


@pytest.mark.parametrize("true_scale", [1.0, 0.04, 9.0])
def test_measurement_noise_scale_finds_a_misstated_r(true_scale):
    # NIS of 3-row updates with innovations sqrt(true_scale) times the stated sigma (R
    # dominating the innovation covariance): the stated R kept when right, else the scale found
    rng = np.random.default_rng(1)
    m = 800
    dof = np.full(m, 3)
    dof[::7] = 0  # fixes without this measurement
    nis = np.where(dof > 0, true_scale * rng.chisquare(3, m), 0.0)
    r = measurement_noise_scale(nis, dof)
    if true_scale == 1.0:
        assert not r.rejected and r.scale == 1.0
    else:
        assert r.rejected and r.scale == pytest.approx(true_scale, rel=0.1)
    assert r.dof == int(dof.sum())
    # bounded, and nothing to go on gives the stated R
    assert measurement_noise_scale(1e-6 * nis, dof).scale == 0.01
    none = measurement_noise_scale(np.zeros(5), np.zeros(5))
    assert none.scale == 1.0 and not none.rejected and math.isnan(none.ratio)
