"""Initial conditions from the aircraft's 1553 bus and the payload's clinometer.

Thresholds: each component within 3 of the sigmas the function reports (which carry the 1553
attitude bias, the clinometer's bias level, the load-station wobble and the rigging yaw prior),
on CDS drops (a load rigidly locked in the aircraft: the paper notes a jumper is not).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import calibration as cal
import pdpas_jax as pj
from pdpas_jax._sim import simulate_drop


def test_load_state_geometry():
    """Heading east, level: an offset 10 m aft and 3 m down puts the load 10 m west, 3 m below."""
    lat, lon, h = jnp.asarray(0.57), jnp.asarray(-1.99), jnp.asarray(1500.0)
    ac = cal.AircraftData(jnp.array([0.0, 0.0, np.pi / 2]), lat, lon, h, jnp.array([0.0, 70.0, 0]))
    rig = jnp.deg2rad(jnp.array([1.0, -2.0, 3.0]))
    s = cal.load_state(ac, rig, jnp.array([-10.0, 0.0, 3.0]))
    r = pj.geodetic_to_ned(s.lat_rad, s.lon_rad, s.h_m, (lat, lon, h))
    np.testing.assert_allclose(np.asarray(r), [0.0, -10.0, 3.0], atol=1e-6)
    C_expected = pj.dcm_from_rpy(ac.rpy) @ pj.dcm_from_rpy(rig)
    np.testing.assert_allclose(
        np.asarray(pj.dcm_from_quat(s.q_nb)), np.asarray(C_expected), atol=1e-12
    )
    # Differentiable in the station offset: d r / d offset = C_na (heading east).
    J = jax.jacfwd(lambda d: pj.geodetic_to_ned(*_pos(cal.load_state(ac, rig, d)), (lat, lon, h)))(
        jnp.zeros(3)
    )
    np.testing.assert_allclose(np.asarray(J), np.asarray(pj.dcm_from_rpy(ac.rpy)), atol=1e-6)


def _pos(s):
    return s.lat_rad, s.lon_rad, s.h_m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_aircraft_initial_state_against_truth(seed):
    sim = simulate_drop("cds", "tactical", seed=seed, duration="short", rate_hz=100.0)
    drop, truth = sim.drop, sim.truth
    # Before the true first motion the load is locked in the aircraft.
    t = min(drop.settings.first_motion, truth["t_first_motion"])
    ic = cal.aircraft_initial_state(drop, t)
    lat, lon, h, q = sim.pose(jnp.asarray(t))
    d_rpy = np.asarray(pj.rpy_from_quat(ic.state.q_nb) - pj.rpy_from_quat(q))
    d_rpy = (d_rpy + np.pi) % (2 * np.pi) - np.pi
    assert np.all(np.abs(d_rpy) < 3 * np.asarray(ic.rpy_sigma)), np.rad2deg(d_rpy)
    # The clinometer fit makes roll and pitch good to ~0.1 deg; yaw keeps the rigging prior.
    assert np.all(np.asarray(ic.rpy_sigma[:2]) < np.deg2rad(0.3))
    o = cal.origin_of(drop)
    r_ic = pj.geodetic_to_ned(ic.state.lat_rad, ic.state.lon_rad, ic.state.h_m, tuple(o))
    r_true = pj.geodetic_to_ned(lat, lon, h, tuple(o))
    assert np.all(np.abs(np.asarray(r_ic - r_true)) < 3 * np.asarray(ic.position_sigma_m))
    # Without the clinometer, roll and pitch are the aircraft's plus a zero rigging: the
    # rigging (0.5-2 deg) is then inside the 2-deg prior sigma, not inside the fitted one.
    ic0 = cal.aircraft_initial_state(drop, t, rigging=(0.0, 0.0, 0.0))
    d0 = np.asarray(pj.rpy_from_quat(ic0.state.q_nb) - pj.rpy_from_quat(q))
    d0 = (d0 + np.pi) % (2 * np.pi) - np.pi
    assert np.all(np.abs(d0) < 3 * np.asarray(ic0.rpy_sigma))
    assert np.max(np.abs(d0[:2])) > np.max(np.abs(d_rpy[:2]))


def test_clinometer_needs_the_aircraft_acceleration():
    """Read naively, the clinometer's last second gives the apparent vertical, degrees off in
    the wobbling run-in; the fit against the 1553-predicted readings is within 0.3 deg."""
    sim = simulate_drop("cds", "tactical", seed=0, duration="short", rate_hz=100.0)
    drop, truth = sim.drop, sim.truth
    t = min(drop.settings.first_motion, truth["t_first_motion"])
    tilt = drop.tilt
    last = tilt[(tilt.t <= t) & (tilt.t > t - 1.0)][["roll_deg", "pitch_deg"]].to_numpy().mean(0)
    q = sim.pose(jnp.asarray(t))[3]
    true_rp = np.rad2deg(np.asarray(pj.rpy_from_quat(q))[:2])
    ic = cal.aircraft_initial_state(drop, t)
    fitted_rp = np.rad2deg(np.asarray(pj.rpy_from_quat(ic.state.q_nb))[:2])
    assert np.max(np.abs(fitted_rp - true_rp)) < 0.3
    assert np.max(np.abs(last - true_rp)) > np.max(np.abs(fitted_rp - true_rp))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_runin_blend_against_truth(seed):
    """The run-in blend (1553 bus + re-broadcast fixes) measures the receiver's white level
    (the simulator's modern receiver: 1.0 / 1.0 / 2.0 m) to 20 %, states a smaller antenna sigma
    than the bus, and puts the load within 3 of its sigmas of the truth."""
    sim = simulate_drop(
        "cds", "tactical", seed=seed, duration="short", rate_hz=100.0, receiver="modern"
    )
    drop, truth = sim.drop, sim.truth
    t = min(drop.settings.first_motion, truth["t_first_motion"]) - 1.0
    r = cal.runin_antenna(drop, t, bus_position_sigma_m=(2.0, 2.0, 3.0))
    assert r is not None and r.fixes > 200
    np.testing.assert_allclose(r.white_m, [1.0, 1.0, 2.0], rtol=0.2)
    assert np.all(r.sigma_n < np.array([2.0, 2.0, 3.0]))
    ic = cal.aircraft_initial_state(drop, t, runin_window_s=60.0)
    assert ic.runin is not None
    lat, lon, h, _ = sim.pose(jnp.asarray(t))
    o = tuple(cal.origin_of(drop))
    r_ic = pj.geodetic_to_ned(ic.state.lat_rad, ic.state.lon_rad, ic.state.h_m, o)
    err = np.asarray(r_ic - pj.geodetic_to_ned(lat, lon, h, o))
    assert np.all(np.abs(err) < 3 * np.asarray(ic.position_sigma_m)), err
    # The paper's step 1 (the default) is the bus sample alone.
    assert cal.aircraft_initial_state(drop, t).runin is None


def test_runin_needs_fixes_inside_the_bus_record():
    sim = simulate_drop("cds", "tactical", seed=0, duration="short", rate_hz=100.0)
    drop = sim.drop
    t0 = float(drop.bus1553["t"].iloc[0])
    assert cal.runin_antenna(drop, t0 + 1.0) is None  # a second of run-in: too few fixes
    t = drop.settings.first_motion - 1.0
    assert cal.runin_antenna(drop, t) is not None
    # A receiver 50 m off the bus (a datum, a shifted record): the sources disagree, no blend.
    gps = drop.gps.copy()
    gps["lat_deg"] = gps["lat_deg"] + 50.0 / 111_000.0
    assert cal.runin_antenna(dataclasses.replace(drop, gps=gps), t) is None
    _check_load_station_fit(sim)


def _check_load_station_fit(sim):
    """The antenna-to-load-station offset from the payload IMU against the 1553 velocity over
    the run-in (the aircraft's pitching makes the along-track offset observable): closer to the
    truth than the stated prior, within 0.3 m along-track; a prior 5 m off is gated (None)."""
    drop, truth = sim.drop, sim.truth
    t = drop.settings.first_motion
    ic = cal.aircraft_initial_state(drop, t)
    fit = cal.fit_load_station(drop, t, np.asarray(ic.rigging_rpy))
    assert fit is not None and fit.samples > 500
    true = np.asarray(truth["antenna_to_load_station_m"])
    prior_err = np.asarray(truth["antenna_to_load_station_prior_m"]) - true
    fit_err = fit.offset_a - true
    assert np.linalg.norm(fit_err) < np.linalg.norm(prior_err), (fit_err, prior_err)
    assert abs(fit_err[0]) < 0.3, fit_err
    assert np.all(np.sqrt(np.diag(fit.cov_a)) <= 0.5)
    # A consumer gyro's turn-on bias (1 deg/s) on the rates, taken off first (the stationary
    # span's estimate): the fit is the unbiased one.
    imu = pj.imu_from_drop(drop)
    b = np.deg2rad([1.0, -0.7, 0.5])
    dt = np.diff(np.asarray(imu.t), prepend=float(imu.t[0]))[:, None]
    biased = imu._replace(dtheta_b=np.asarray(imu.dtheta_b) + b * dt)
    rig = np.asarray(ic.rigging_rpy)
    taken_off = cal.fit_load_station(drop, t, rig, imu=biased, gyro_bias_b=b)
    np.testing.assert_allclose(taken_off.offset_a, fit.offset_a, atol=1e-6)
    off = dataclasses.replace(
        drop,
        settings=dataclasses.replace(
            drop.settings, antenna_to_load_station_m=tuple(true + [5.0, 0.0, 0.0])
        ),
    )
    assert cal.fit_load_station(off, t, np.asarray(ic.rigging_rpy)) is None
    _check_poor_sensor_fit(drop, t, rig, true, fit)
    _check_rigging_error_in_fit(drop, t, rig, true, np.asarray(ic.rigging_sigma))


def _check_rigging_error_in_fit(drop, t, rig, true, rigging_sigma):
    """A rigging yaw 3 deg off (its prior is 2 deg: the clinometer sees roll and pitch only)
    rotates the rate into the aircraft frame and the fitted offset with it: 0.45 m lateral at
    4.5 of its sigmas without the rigging's error in the fit, within 2 sigma with it."""
    off = rig + np.deg2rad([0.0, 0.0, 3.0])
    plain = cal.fit_load_station(drop, t, off)
    assert abs(plain.offset_a[1] - true[1]) > 3.0 * np.sqrt(plain.cov_a[1, 1])
    got = cal.fit_load_station(drop, t, off, rigging_sigma_rad=rigging_sigma)
    err = got.offset_a - true
    assert np.all(np.abs(err) < 2.0 * np.sqrt(np.diag(got.cov_a))), (err, got.cov_a)


def _check_poor_sensor_fit(drop, t, rig, true, fit):
    """A poor sensor on the same run-in: a paper-grade gyro's white noise (ARW 3 deg/sqrt(h))
    and a consumer accelerometer's thermal drift (5 mg over the 60 s window, along the
    aircraft's axis). Noise on the rate regressor biases least squares towards a zero offset
    (errors in variables: read over one bus interval it put the along-track offset 1-2.5 m
    towards the antenna), and a drifting bias is not a constant acceleration error: with the
    rows averaged over 1 s and the velocity nuisance a spline, the fit stays within 0.35 m
    along-track and within 2.5 of its sigmas on every axis."""
    imu = pj.imu_from_drop(drop)
    ti = np.asarray(imu.t)
    dt = np.diff(ti, prepend=ti[0])[:, None]
    rng = np.random.default_rng(11)
    arw = np.deg2rad(3.0) / 60.0  # rad/sqrt(s)
    dth = np.asarray(imu.dtheta_b) + rng.standard_normal((ti.size, 3)) * arw * np.sqrt(dt)
    ramp = np.clip((ti - (t - 61.0)) / 60.0, 0.0, 1.0)[:, None] * [5e-3 * 9.80665, 0.0, 0.0]
    poor = imu._replace(dtheta_b=dth, dv_b=np.asarray(imu.dv_b) + ramp * dt)
    got = cal.fit_load_station(drop, t, rig, imu=poor, gyro_bias_sigma_rad_s=1e-3)
    assert got is not None
    err = got.offset_a - true
    assert abs(err[0]) < 0.35, err
    assert np.all(np.abs(err) < 2.5 * np.sqrt(np.diag(got.cov_a))), (err, got.cov_a)
    # the clean sensor's fit is not made worse by the blocks and the spline
    assert abs(fit.offset_a[0] - true[0]) < 0.3
