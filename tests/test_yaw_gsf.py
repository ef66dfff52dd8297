"""Heading from any start (yaw Gaussian-sum bank) and the coarse alignment built on it.

Simulated: a manoeuvring flight synthesised exactly (imu_from_pose) with tactical-grade sensor
errors, eight grid starts 45 deg apart must all end on the true yaw. Real: the PX4 flight log
(../shared/data/px4-log376, dropouts included) has no heading truth, so the eight starts must
agree. NaveGo's set: the coarse alignment without ``ini_align`` must find its yaw.
"""

import glob
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax._estimation.alignment import coarse_align
from pdpas_jax._estimation.yaw_gsf import level_rp, yaw_converged, yaw_gsf


def _shared() -> Path | None:
    for p in Path(__file__).resolve().parents:
        if (p / "shared" / "data").is_dir():
            return p / "shared" / "data"
    return None


DATA = _shared()
STARTS = np.radians(np.arange(0.0, 360.0, 45.0))
LAT0, LON0 = math.radians(32.5), math.radians(-114.6)


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _pose(t):
    n = 40.0 * jnp.sin(0.15 * t)
    e = 25.0 * (1.0 - jnp.cos(0.3 * t))
    h = 100.0 + 2.0 * jnp.sin(0.1 * t)
    rpy = jnp.stack([0.1 * jnp.sin(0.5 * t), 0.08 * jnp.cos(0.4 * t), 1.2 + 0.3 * jnp.sin(0.2 * t)])
    r = 6378137.0
    return LAT0 + n / r, LON0 + e / (r * math.cos(LAT0)), h, pj.quat_from_rpy(rpy)


@pytest.fixture(scope="module")
def sim_record():
    from pdpas_jax._sim._sensor_models import corrupt_imu

    t = np.arange(0.0, 60.0, 0.01)
    ideal = pj.imu_from_pose(_pose, jnp.asarray(t))
    imu, _ = corrupt_imu(ideal, pj.IMU_PRESETS["tactical"], seed=3)
    truth = pj.states_from_pose(_pose, jnp.asarray(t[::20]))
    rng = np.random.default_rng(4)
    v = np.asarray(truth.v_n) + 0.1 * rng.standard_normal((t[::20].size, 3))
    yaw_true = np.asarray(pj.rpy_from_quat(pj.states_from_pose(_pose, jnp.asarray(t)).q_nb))[:, 2]
    return imu, t[::20], v, t, yaw_true


def test_level_rp_inverts_the_attitude():
    rpy = jnp.array([0.3, -0.2, 2.0])
    a_n = jnp.array([1.5, -0.7, 0.4])
    f_b = pj.dcm_from_rpy(rpy).T @ (a_n - jnp.array([0.0, 0.0, 9.80665]))
    np.testing.assert_allclose(np.asarray(level_rp(f_b, a_n, rpy[2])), np.asarray(rpy[:2]),
                               atol=1e-12)


def test_yaw_converged_needs_the_hold():
    t = jnp.arange(0.0, 20.0, 0.1)
    sigma = jnp.where((t > 3.0) & (t < 5.0) | (t > 8.0), 0.01, 1.0)
    v = yaw_converged(t, sigma**2, 0.05, 5.0)
    assert bool(v.converged)
    assert float(v.t) == pytest.approx(13.1, abs=1e-9)  # 8.1 + 5 s (the 2-s run is too short)
    assert not bool(yaw_converged(t, sigma**2, 0.05, 30.0).converged)


def test_eight_starts_converge_to_the_true_yaw(sim_record):
    imu, gps_t, gps_v, t, yaw_true = sim_record
    res = yaw_gsf(imu, gps_t, gps_v, 0.1, yaw0_rad=STARTS)
    yaw = np.degrees(np.asarray(res.yaw))  # (8, steps)
    truth = np.degrees(np.interp(np.asarray(res.t), t, np.unwrap(yaw_true)))
    err = _wrap_deg(yaw - truth)
    late = np.asarray(res.t) > 20.0
    assert np.median(np.abs(err[:, late])) < 1.0
    assert np.max(np.abs(err[:, late])) < 3.0  # measured 2.6 deg at worst, ~1 deg typical
    assert np.all(np.abs(err[:, -1]) < 1.0)
    assert np.ptp(yaw[:, -1]) < 0.5
    # the sigma is conservative (consumer-MEMS defaults: ~5 deg here) but never too small
    sigma = np.degrees(np.sqrt(np.asarray(res.yaw_var)))
    assert np.all(np.abs(err[:, late]) < 3.0 * sigma[:, late])
    for s in range(len(STARTS)):
        v = yaw_converged(res.t, res.yaw_var[s], math.radians(10.0), 5.0)
        assert bool(v.converged) and float(v.t) < 30.0


def test_bank_runs_its_programs_through_the_runner_with_the_same_result(sim_record):
    """The bank's compiled programs go through ``pdpas_jax.set_program_runner`` (the hook by
    which ``pdpas`` runs them from stored executables, no tracing in a warm process), and a
    runner that calls them gives exactly the plain result."""
    imu, gps_t, gps_v, _, _ = sim_record
    plain = yaw_gsf(imu, gps_t, gps_v, 0.1, yaw0_rad=STARTS[:2])
    seen = []

    def runner(name, jitted, *args, **static):
        seen.append(name)
        return jitted(*args, **static)

    previous = pj.set_program_runner(runner)
    try:
        routed = yaw_gsf(imu, gps_t, gps_v, 0.1, yaw0_rad=STARTS[:2])
    finally:
        pj.set_program_runner(previous)
    assert {"yaw_gsf_chunk", "yaw_gsf_compose", "yaw_gsf_rotvec", "yaw_gsf_level",
            "quat_from_rpy"} <= set(seen)  # fmt: skip
    assert seen.count("yaw_gsf_chunk") == math.ceil(len(plain.t) / 2048)  # one per chunk
    for a, b in zip(plain, routed, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert all(isinstance(x, np.ndarray) for x in routed)  # host arrays: no eager indexing


def _px4():
    import pandas as pd

    folder = DATA / "px4-log376"
    s = pd.read_csv(glob.glob(str(folder / "*_sensor_combined_0.csv"))[0])
    g = pd.read_csv(glob.glob(str(folder / "*_vehicle_gps_position_0.csv"))[0])
    t0 = s.timestamp.to_numpy()[0]
    t = (s.timestamp.to_numpy() - t0) * 1e-6
    gyro = s[[f"gyro_rad[{i}]" for i in range(3)]].to_numpy()
    acc = s[[f"accelerometer_m_s2[{i}]" for i in range(3)]].to_numpy()
    imu = pj.Imu(
        t=t,
        dtheta_b=gyro * s.gyro_integral_dt.to_numpy()[:, None] * 1e-6,
        dv_b=acc * s.accelerometer_integral_dt.to_numpy()[:, None] * 1e-6,
    )
    gps_t = (g.timestamp.to_numpy() - t0) * 1e-6
    v = g[["vel_n_m_s", "vel_e_m_s", "vel_d_m_s"]].to_numpy()
    return imu, gps_t, v, g.s_variance_m_s.to_numpy()


@pytest.mark.skipif(DATA is None or not (DATA / "px4-log376").is_dir(), reason="no shared data")
def test_px4_log_eight_starts_agree():
    imu, gps_t, v, sig = _px4()
    t = np.asarray(imu.t)
    still = t < 3.4  # the motionless span before take-off (~3.6 s): the gyro bias
    bias = np.asarray(imu.dtheta_b)[1:][still[1:]].sum(axis=0) / (t[still][-1] - t[0])
    res = yaw_gsf(imu, gps_t, v, sig, yaw0_rad=STARTS, gyro_bias_b=bias,
                  gyro_bias_sigma_rad_s=2e-3)
    tr = np.asarray(res.t)
    assert bool(np.any(np.asarray(res.gap) & (tr > 46.0) & (tr < 49.0)))  # the 2.24-s dropout
    yaw = np.degrees(np.unwrap(np.asarray(res.yaw), axis=1))
    yaw = yaw - 360.0 * np.round((yaw - yaw[:1]) / 360.0)  # same branch as start 0
    after = tr > 25.0  # ~20 s after take-off
    spread = np.ptp(yaw[:, after], axis=0)
    assert np.max(spread) <= 2.0
    assert spread[-1] <= 2.0
    # every start knows its heading to 10 deg (weak excitation: a 13 m x 10 m flight)
    for s in range(len(STARTS)):
        assert bool(yaw_converged(res.t, res.yaw_var[s], math.radians(10.0), 5.0).converged)


@pytest.mark.skipif(DATA is None or not (DATA / "navego-synthetic").is_dir(),
                    reason="no shared data")
def test_coarse_alignment_finds_navego_yaw_without_ini_align():
    import scipy.io as sio

    folder = DATA / "navego-synthetic"

    def load(name):
        return sio.loadmat(folder / f"{name}.mat", squeeze_me=True, struct_as_record=False)[name]

    ref, gnss = load("ref"), load("gnss")
    n = 200 * 100  # the first 100 s: the first turn gives the heading
    for name, tol in (("imu2", 3.0), ("imu1", 6.0)):
        # imu1 (ADIS16405) has 50 mg accelerometer turn-on biases: a lateral bias over the
        # take-off's forward acceleration tilts the heading by degrees until the turns
        m = load(name)
        imu = pj.imu_from_rates(np.asarray(m.t[:n]), np.asarray(m.wb[:n]), np.asarray(m.fb[:n]))
        a = coarse_align(imu, gnss.t, gnss.vel, float(np.max(gnss.stdv)))
        assert a.converged and a.t < 90.0
        yaw_true = math.degrees(float(np.interp(a.t, ref.t, np.unwrap(ref.yaw))))
        err = _wrap_deg(math.degrees(a.rpy_rad[2]) - yaw_true)
        assert abs(err) < tol, (name, err)
        assert abs(err) < 3.0 * math.degrees(a.rpy_sigma_rad[2])
        rp_true = np.degrees([np.interp(a.t, ref.t, ref.roll), np.interp(a.t, ref.t, ref.pitch)])
        assert np.all(np.abs(np.degrees(a.rpy_rad[:2]) - rp_true) < 3.0)
        np.testing.assert_allclose(a.v_n, [np.interp(a.t, ref.t, ref.vel[:, i]) for i in range(3)],
                                   atol=0.3)
