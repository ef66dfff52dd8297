"""kind = "flight" processing helpers (pdpas_jax.app._flight, prepare_flight)."""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pandas as pd

import pdpas_jax as pj
from pdpas_jax._core.rotation import quat_from_rpy, rpy_from_quat
from pdpas_jax._data.gaps import ImuGap
from pdpas_jax.app._flight import _qmul, body_rotation, flight_biases, flight_noise, gap_growth
from pdpas_jax.app._prepare import flight_events
from pdpas_jax.app._sensor_model import turn_on_priors


def _flight(n=500, rate=100.0, noise=None):
    t = np.arange(n) / rate
    imu = pd.DataFrame(
        {
            "t": t,
            "dthx": 0.0,
            "dthy": 0.0,
            "dthz": 0.0,
            "dvx": 0.0,
            "dvy": 0.0,
            "dvz": -9.80665 / rate,
        }
    )
    gps = pd.DataFrame(
        {
            "t": t[::20] + 0.003,
            "lat_deg": 45.0,
            "lon_deg": 7.0,
            "h_m": 100.0,
            "vn": 0.0,
            "ve": 0.0,
            "vd": 0.0,
        }
    )
    s = pj.DropSettings(
        origin=(45.0, 7.0, 100.0),
        imu_kind="increments",
        imu_rate_hz=rate,
        kind="flight",
        **(noise or {}),
    )
    return pj.Drop(None, s, 0.0, imu, gps)


def test_body_rotation_composes_a_constant_turn():
    rate, n = 0.3, 1001  # rad/s about z, 10 s at 100 Hz
    dth = np.zeros((n, 3))
    dth[:, 2] = rate / 100.0
    q = body_rotation(dth, np.zeros(3))
    yaw = float(rpy_from_quat(jnp.asarray(q))[2])
    assert math.isclose(yaw, rate * 10.0, abs_tol=1e-9)
    # carrying an attitude back: q_nb0 = q_nbk * conj(q_b0bk) restores the start
    q_nb0 = np.asarray(quat_from_rpy(jnp.array([0.1, -0.05, 0.7])))
    q_nbk = _qmul(q_nb0, q)
    back = _qmul(q_nbk, q * np.array([1, -1, -1, -1]))
    np.testing.assert_allclose(back, q_nb0, atol=1e-12)


def test_flight_events_detect_nothing_of_a_drop():
    d = _flight()
    ev = flight_events(d, d.imu["t"].to_numpy())
    assert ev.exit is None and ev.impact is None and ev.opening_shock is None
    assert ev.first_motion == 0.0 and math.isclose(ev.gps_acquired, 0.003)


def test_flight_noise_is_never_tactical_and_says_where_it_came_from():
    d = _flight()
    imu = pj.imu_from_drop(d)
    new, info = flight_noise(d, imu)
    s = new.settings
    # the consumer-MEMS floor (noise_id.CONSUMER_MEMS_DEFAULT): 0.6 deg/rt(h), 20 deg/h, 0.3 mg
    assert s.gyro_arw_deg_rt_h >= 0.6 - 1e-12 and s.gyro_bias_instability_deg_h >= 20.0 - 1e-9
    assert s.accel_bias_instability_mg >= 0.3 - 1e-12
    assert "consumer-MEMS" in info["source"] or "Allan" in info["source"]
    stated = dict(
        gyro_arw_deg_rt_h=0.1,
        gyro_bias_instability_deg_h=1.0,
        accel_vrw_m_s_rt_h=0.01,
        accel_bias_instability_mg=0.05,
    )
    same, info2 = flight_noise(_flight(noise=stated), imu)
    assert info2["source"] == "drop.toml [imu] priors" and same.settings.gyro_arw_deg_rt_h == 0.1


def test_gap_growth_scales_with_the_gap():
    g = ImuGap(10.0, 12.0, 1, 200, False, np.array([0.03, 0.04, 0.1]), np.array([0.2, 0.1, 0.1]))
    grow = gap_growth(g)
    np.testing.assert_allclose(grow["att_rad"], [0.05, 0.05, 0.1])
    v = math.hypot(0.2, 9.80665 * 0.05 * 2.0 / 2.0)
    np.testing.assert_allclose(grow["vel_m_s"], v)
    np.testing.assert_allclose(grow["pos_m"], v * 1.0)


def test_flight_biases_start_at_the_turn_on_bias_the_drop_states():
    # NaveGo's ADIS16405 has a 3 deg/s turn-on bias and a 25 deg/h instability: a prior of
    # ten instabilities (250 deg/h) is 40x too tight and pushed the bias the filter could not
    # take into the misalignment states, which trade against the attitude (issue 12).
    d = _flight(noise=dict(gyro_bias_instability_deg_h=25.2, accel_bias_instability_mg=0.2))
    g, a = math.radians(25.2) / 3600.0, 0.2 * 9.80665e-3
    default = turn_on_priors(d, g, a)
    assert math.isclose(default[0], 10.0 * g) and math.isclose(default[1], 3e-3 * 9.80665)
    raw = {"imu": {"gyro_turn_on_bias_deg_h": -10800.0, "accel_turn_on_bias_mg": 50.0}}
    stated = dataclasses.replace(d, settings=dataclasses.replace(d.settings, raw=raw))
    g_on, a_on = turn_on_priors(stated, g, a)
    assert math.isclose(g_on, math.radians(3.0)) and math.isclose(a_on, 50e-3 * 9.80665)
    # a record turning from its first sample: no motionless span, biases from the flight fit
    # with the stated prior
    turning = stated.imu.copy()
    turning["dthz"] = 0.3 / 100.0
    imu = pj.imu_from_drop(dataclasses.replace(stated, imu=turning))
    noise = dict(gyro_bias_instability_deg_h=25.2, accel_bias_instability_mg=0.2)
    errors, (sig_g, sig_a), info = flight_biases(imu, None, 0.8, noise, (g_on, a_on))
    assert "no motionless span" in info["source"]
    np.testing.assert_allclose(sig_g, g_on)
    np.testing.assert_allclose(sig_a, a_on)
    np.testing.assert_allclose(np.asarray(errors.gyro_bias), 0.0)


def test_cv_mask_keeps_its_windows_inside_uninterrupted_fixes():
    from pdpas_jax.app._flight import CV_MARGIN_S, cv_mask

    t = np.arange(0.0, 160.0, 0.2)
    t = t[(t < 46.0) | (t > 48.8)]  # a logger dropout takes the GPS too
    t = np.concatenate([t, [np.nan] * 7])  # padding
    m = cv_mask(t)
    assert not m[np.isnan(t)].any() and m.sum() > 100
    tw = t[m]
    starts = np.concatenate([[tw[0]], tw[1:][np.diff(tw) > 1.0]])
    ends = np.concatenate([tw[:-1][np.diff(tw) > 1.0], [tw[-1]]])
    lengths = np.round(ends - starts + 0.2)
    assert set(lengths) <= {10.0, 20.0} and len(lengths) >= 3
    for a, b in zip(starts, ends, strict=True):  # no window holds or adjoins the dropout
        assert b + CV_MARGIN_S < 46.0 or a - CV_MARGIN_S > 48.8


def test_process_noise_scale_brings_withheld_errors_to_their_sigma():
    """A stand-in for the filter and smoother whose position sigma grows as sqrt(scale) and
    whose error at the withheld fixes is 4 times the unscaled sigma: the scale found is ~16
    (the median normalised square matched within the tolerance), and 1 where the sigma
    already covers the error."""
    from types import SimpleNamespace

    from pdpas_jax._core.earth import radii
    from pdpas_jax.app._flight import process_noise_scale, withhold

    rng = np.random.default_rng(3)
    t = np.arange(0.0, 120.0, 0.2)
    n = t.size
    lat0 = math.radians(30.0)
    fixes = pj.GpsFixes(
        t=jnp.asarray(t),
        lat_rad=jnp.full(n, lat0),
        lon_rad=jnp.full(n, 1.8),
        h_m=jnp.full(n, 100.0),
        v_n=jnp.zeros((n, 3)),
        pos_sigma_m=jnp.full(n, 0.01),
        vel_sigma_m_s=jnp.full(n, 0.1),
    )
    e = rng.normal(size=(n, 3))  # truth: 1 m errors across the outages
    R_M, R_N = (float(x) for x in radii(lat0))

    def make(sigma0):
        def run_pass(f, noise):
            assert np.isnan(np.asarray(f.t)).sum() > 0  # some fixes withheld, shapes kept
            s = noise.gyro_arw**2  # the stand-in reads the scale back from the noise
            nav = SimpleNamespace(
                t=jnp.asarray(t),
                lat_rad=jnp.asarray(lat0 - e[:, 0] / (R_M + 100.0)),
                lon_rad=jnp.asarray(1.8 - e[:, 1] / ((R_N + 100.0) * math.cos(lat0))),
                h_m=jnp.asarray(100.0 + e[:, 2]),
                q_nb=jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1)),
            )
            sig = np.full((n, 15), sigma0 * math.sqrt(s))
            return None, SimpleNamespace(nav=nav, sigma=jnp.asarray(sig))

        return run_pass

    noise = pj.NoiseSpec(1.0, 1.0, 0.0, 0.0, gyro_bias_rw=1.0, accel_bias_rw=1.0)
    scale, info = process_noise_scale(make(0.25), fixes, noise, jnp.zeros(3))
    assert 16.0 / 1.3 < scale < 16.0 * 1.3, info
    assert len(info["trace"]) <= 9  # bracket + bisections: a handful of passes
    scale, info = process_noise_scale(make(1.5), fixes, noise, jnp.zeros(3))
    assert scale == 1.0 and info["ratio"] < 1.0
    kept = withhold(fixes, np.arange(n) % 3 == 0)
    assert np.isfinite(np.asarray(kept.t)).sum() == n - len(range(0, n, 3))
    assert np.all(np.diff(np.asarray(kept.t)[: n - len(range(0, n, 3))]) > 0)
