"""Error-state EKF and RTS smoother: simulate -> filter/smooth -> compare with truth.

One analytic flight (``_analytic.dynamic``: 40-80 m/s, turns, a 2 Hz swing, a 3 g shock at
40 s) at 100 Hz for 100 s, a tactical-grade IMU (0.3 deg/sqrt(h) ARW, 0.06 m/s/sqrt(h) VRW,
turn-on biases drawn from 30 deg/h and 2 mg), 5 Hz GPS off the IMU grid (by 3.7 ms) with
2 m horizontal, 3 m vertical and 0.1 m/s white noise at an antenna 1.3 m from the IMU, and
initial errors drawn from the filter's own initial covariance. The outage runs from 60 s to
90 s; GPS returns for the last 10 s.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax import (
    GpsFixes,
    NoiseSpec,
    ekf_filter,
    filter_init,
    filter_step,
    initial_covariance,
    iter_chunks,
    validate_filter_inputs,
)
from pdpas_jax._core import analytic as _analytic
from pdpas_jax._core.strapdown import _step_forward, step_inputs
from pdpas_jax._estimation.error_dynamics import error_dynamics, inject
from pdpas_jax._estimation.smoother import rts_smooth

RATE_HZ = 100.0
DURATION_S = 100.0
OUTAGE_S = (60.0, 90.0)
GPS_PERIOD_S = 0.2
GPS_OFFSET_S = 0.0037
LEVER_ARM_B = np.array([0.4, -0.3, -1.2])
POS_SIGMA_M = np.array([2.0, 2.0, 3.0])  # north, east, down
VEL_SIGMA_M_S = 0.1
GYRO_ARW = 0.3 * math.pi / 180.0 / 60.0  # rad/sqrt(s)
ACCEL_VRW = 0.06 / 60.0  # m/s/sqrt(s)
GYRO_TURN_ON = 30.0 * math.pi / 180.0 / 3600.0  # rad/s, 1-sigma
ACCEL_TURN_ON = 2e-3 * 9.80665  # m/s^2, 1-sigma
INIT_SIGMAS = dict(pos=3.0, vel=0.3, att=(0.003, 0.003, 0.01))
NOISE = NoiseSpec.from_datasheet(0.3, 5.0, 0.06, 0.1)  # random-walk bias model
P0 = initial_covariance(
    INIT_SIGMAS["pos"], INIT_SIGMAS["vel"], INIT_SIGMAS["att"], GYRO_TURN_ON, ACCEL_TURN_ON
)
N_SEEDS = 8  # Monte Carlo runs for the covariance checks

TRACES = {"single": 0}


def _run(initial, imu, gps, errors):
    result = ekf_filter(initial, P0, imu, gps, NOISE, jnp.asarray(LEVER_ARM_B), errors=errors)
    return result, rts_smooth(result)


def _counted(initial, imu, gps, errors):
    TRACES["single"] += 1
    return _run(initial, imu, gps, errors)


_run_single = jax.jit(_counted)  # filter and smoother of one record, compiled once per shape


def run_single(initial, imu, gps, errors=None):
    errors = pj.SensorErrors.zeros() if errors is None else errors
    # Strong float64 leaves: a weakly typed array (jnp.full with a Python float) is another
    # jit cache key.
    return _run_single(
        initial, imu, gps, jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), errors)
    )


@pytest.fixture(scope="module")
def world():
    pose = _analytic.dynamic(shock_time_s=40.0, shock_g=3.0)
    t = jnp.arange(int(DURATION_S * RATE_HZ) + 1) / RATE_HZ
    ideal = jax.jit(lambda tt: pj.imu_from_pose(pose, tt, nodes=3))(t)
    truth = jax.jit(lambda tt: pj.states_from_pose(pose, tt))(t)

    def antenna_e(tt):
        lat, lon, h, q = pose(tt)
        lever_n = pj.quat_rotate(q, jnp.asarray(LEVER_ARM_B))
        return pj.geodetic_to_ecef(lat, lon, h) + pj.dcm_en(lat, lon) @ lever_n

    @jax.jit
    @jax.vmap
    def antenna_fix(tt):
        r_e, rate_e = jax.jvp(antenna_e, (tt,), (jnp.ones_like(tt),))
        lat, lon, h = pj.ecef_to_geodetic(r_e)
        return lat, lon, h, pj.dcm_en(lat, lon).T @ rate_e

    t_gps = np.arange(GPS_PERIOD_S, DURATION_S, GPS_PERIOD_S) + GPS_OFFSET_S
    fixes = [np.asarray(x) for x in antenna_fix(jnp.asarray(t_gps))]
    return dict(t=t, ideal=ideal, truth=truth, t_gps=t_gps, fixes=fixes)


def make_run(world, seed, outage=None):
    """Noisy IMU, noisy GPS and an initial state drawn from P0, for one seed."""
    rng = np.random.default_rng(seed)
    t, truth = world["t"], world["truth"]
    b_g = rng.normal(0.0, GYRO_TURN_ON, 3)
    b_a = rng.normal(0.0, ACCEL_TURN_ON, 3)
    errors = pj.SensorErrors.zeros()._replace(
        gyro_bias=jnp.asarray(b_g), accel_bias=jnp.asarray(b_a)
    )
    measured = pj.apply_sensor_errors(world["ideal"], errors)
    sqrt_dt = math.sqrt(1.0 / RATE_HZ)
    n = t.shape[0]
    dtheta = np.asarray(measured.dtheta_b) + rng.normal(0.0, GYRO_ARW * sqrt_dt, (n, 3))
    dv = np.asarray(measured.dv_b) + rng.normal(0.0, ACCEL_VRW * sqrt_dt, (n, 3))
    imu = pj.Imu(t, jnp.asarray(dtheta), jnp.asarray(dv))

    lat, lon, h, v_n = world["fixes"]
    m = lat.shape[0]
    R_M, R_N = (np.asarray(x) for x in pj.radii(lat))
    noise = rng.normal(0.0, POS_SIGMA_M, (m, 3))
    lat = lat + noise[:, 0] / (R_M + h)
    lon = lon + noise[:, 1] / ((R_N + h) * np.cos(lat))
    h = h - noise[:, 2]
    v_n = v_n + rng.normal(0.0, VEL_SIGMA_M_S, (m, 3))
    t_gps = world["t_gps"].copy()
    if outage is not None:
        t_gps[(t_gps > outage[0]) & (t_gps < outage[1])] = np.nan  # padding: ignored
    gps = GpsFixes(
        *(jnp.asarray(x) for x in (t_gps, lat, lon, h, v_n)),
        jnp.tile(jnp.asarray(POS_SIGMA_M), (m, 1)),
        jnp.full(m, VEL_SIGMA_M_S),
    )

    s0 = jax.tree.map(lambda x: x[0], truth)
    dx = np.concatenate(
        [
            rng.normal(0.0, INIT_SIGMAS["pos"], 3),
            rng.normal(0.0, INIT_SIGMAS["vel"], 3),
            rng.normal(0.0, INIT_SIGMAS["att"]),
            np.zeros(6),
        ]
    )
    # The initial error (truth - initial) is dx, so the initial state is truth "minus" dx.
    initial, _, _ = inject(s0, jnp.zeros(3), jnp.zeros(3), -jnp.asarray(dx))
    return initial, imu, gps, b_g, b_a


def nav_error(truth, nav):
    """(N, 9) truth minus estimate: NED position (m), velocity (m/s), psi (rad)."""
    R_M, R_N = pj.radii(truth.lat_rad)
    dr = jnp.stack(
        [
            (truth.lat_rad - nav.lat_rad) * (R_M + truth.h_m),
            (truth.lon_rad - nav.lon_rad) * (R_N + truth.h_m) * jnp.cos(truth.lat_rad),
            nav.h_m - truth.h_m,
        ],
        axis=-1,
    )
    psi = pj.rotvec_from_quat(pj.quat_multiply(truth.q_nb, pj.quat_conjugate(nav.q_nb)))
    return np.asarray(jnp.concatenate([dr, truth.v_n - nav.v_n, psi], axis=-1))


def _stack(items):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *items)


@pytest.fixture(scope="module")
def monte_carlo(world):
    runs = [make_run(world, seed, OUTAGE_S) for seed in range(N_SEEDS)]
    outs = [run_single(*run[:3]) for run in runs]  # a loop keeps the update's cond a branch
    result, smooth = (_stack([o[i] for o in outs]) for i in range(2))
    truth = world["truth"]
    t = np.asarray(world["t"])
    return dict(
        runs=runs,
        result=result,
        smooth=smooth,
        err_f=np.stack([nav_error(truth, o[0].nav) for o in outs]),
        err_s=np.stack([nav_error(truth, o[1].nav) for o in outs]),
        sig_f=np.asarray(result.sigma[..., :9]),
        sig_s=np.asarray(smooth.sigma[..., :9]),
        outage=(t > OUTAGE_S[0]) & (t < OUTAGE_S[1]),
        converged=(t > 30.0) & (t < OUTAGE_S[0]),
    )


# ----------------------------------------------------------------------------- accuracy


def test_converges_with_gps_throughout(world):
    initial, imu, gps, b_g, b_a = make_run(world, 0)
    result, _ = run_single(initial, imu, gps)
    err = nav_error(world["truth"], result.nav)
    late = np.asarray(world["t"]) > 30.0
    rms = np.sqrt(np.mean(err[late] ** 2, axis=0))
    # Measured: 0.17, 0.18, 0.13 m; 0.022, 0.018, 0.013 m/s; tilt 0.03 deg, heading 0.12 deg.
    assert np.all(rms[0:3] < 0.5 * POS_SIGMA_M), rms[0:3]
    assert np.all(rms[3:6] < 0.5 * VEL_SIGMA_M_S), rms[3:6]
    assert np.all(rms[6:9] < np.deg2rad([0.1, 0.1, 0.5])), np.rad2deg(rms[6:9])
    # Constant biases: from 30 deg/h and 2 mg turn-on draws to within a quarter of the bias
    # (measured: 20% for the gyros, 4 deg/h of 20; 3% for the accelerometers) and 3 reported
    # sigmas per axis.
    for est, true, sig in (
        (result.gyro_bias[-1], b_g, result.sigma[-1, 9:12]),
        (result.accel_bias[-1], b_a, result.sigma[-1, 12:15]),
    ):
        miss = np.asarray(est) - true
        assert np.linalg.norm(miss) < 0.25 * np.linalg.norm(true), (est, true)
        assert np.all(np.abs(miss) < 3.0 * np.asarray(sig)), (miss, sig)
    assert int(result.updates.applied.sum()) == 2 * int(np.isfinite(world["t_gps"]).sum())


def consistency(err, sig):
    """Per group (position, velocity, attitude; 3 axes each), pooled over runs and samples:
    the fraction of |err| < 2 sigma and RMS(err / sigma)."""
    inside = np.mean(np.abs(err) < 2.0 * sig, axis=(0, 1)).reshape(3, 3).mean(axis=1)
    ratio = np.sqrt(np.mean((err / sig) ** 2, axis=(0, 1)).reshape(3, 3).mean(axis=1))
    return inside, ratio


# The criterion of the covariance tests, over 8 runs, per group: at least 85% of the errors
# inside 2 sigma (95.4% for a perfectly consistent filter; the errors of one run are strongly
# correlated in time, so 8 runs are few independent samples) and RMS(err / sigma) in
# [0.6, 1.4] (neither over- nor underconfident). Measured on three disjoint sets of 8 seeds
# over the outage: 0.87-1.0 inside and ratios 0.83-1.22 (filter), 0.94-1.0 and 0.72-1.04
# (smoother); the same filter with a Gauss-Markov bias model (overconfident, see NoiseSpec)
# fails it on all three sets (attitude: 0.64-0.84 inside, ratio up to 2.0).
MIN_INSIDE_2SIGMA = 0.85
RATIO_RANGE = (0.6, 1.4)


def assert_consistent(err, sig):
    inside, ratio = consistency(err, sig)
    assert np.all(inside >= MIN_INSIDE_2SIGMA), inside
    assert np.all((ratio > RATIO_RANGE[0]) & (ratio < RATIO_RANGE[1])), ratio


def test_outage_covariance_is_honest(monte_carlo):
    mc = monte_carlo
    out = mc["outage"]
    assert_consistent(mc["err_f"][:, out], mc["sig_f"][:, out])
    # The covariance grew honestly: the horizontal sigma at the end of the outage is many times
    # its value before (measured at least 17x), as the error is.
    k0, k1 = np.flatnonzero(out)[[0, -1]]
    growth = mc["sig_f"][:, k1, 0:2] / mc["sig_f"][:, k0, 0:2]
    assert np.all(growth > 5.0), growth


def test_smoother_beats_filter_in_outage(monte_carlo):
    mc = monte_carlo
    out = mc["outage"]
    rms_f = np.sqrt(np.mean(mc["err_f"][:, out, 0:3] ** 2, axis=(0, 1)))
    rms_s = np.sqrt(np.mean(mc["err_s"][:, out, 0:3] ** 2, axis=(0, 1)))
    # Measured factors 0.15, 0.10 and 0.50 (north, east, down; 0.10-0.20 and 0.13-0.50 on
    # two other seed sets: the down channel is aided by the GPS vertical velocity throughout
    # and its fixes are noisier, 3 m).
    assert np.all(rms_s < np.array([0.4, 0.4, 0.7]) * rms_f), (rms_s, rms_f)
    assert np.all(mc["sig_s"][:, out] <= mc["sig_f"][:, out] * (1.0 + 1e-9))
    assert np.mean(mc["sig_s"][:, out, 0:3]) < 0.5 * np.mean(mc["sig_f"][:, out, 0:3])
    assert_consistent(mc["err_s"][:, out], mc["sig_s"][:, out])
    # Where GPS is present the smoother is consistent too, and the last sample is the filter's.
    conv = mc["converged"]
    assert_consistent(mc["err_s"][:, conv], mc["sig_s"][:, conv])
    np.testing.assert_array_equal(mc["smooth"].sigma[:, -1], mc["result"].sigma[:, -1])


def test_gate_rejects_outlier_and_reports_it(world):
    initial, imu, gps, _, _ = make_run(world, 1)
    bad = 150  # the fix at 30.2 s: 40 m north
    R_M, _ = pj.radii(gps.lat_rad[bad])
    gps = gps._replace(lat_rad=gps.lat_rad.at[bad].add(40.0 / (R_M + gps.h_m[bad])))
    result, _ = run_single(initial, imu, gps)
    rejected = np.asarray(result.fix_updates.rejected)
    assert rejected[bad, 0] and not rejected[bad, 1]
    assert rejected[:, 0].sum() <= 2, np.flatnonzero(rejected[:, 0])  # p = 1e-4 per fix
    assert float(result.fix_updates.nis[bad, 0]) > 100.0
    k = int(result.fix_index[bad])
    err = nav_error(world["truth"], result.nav)
    assert np.all(np.abs(err[k : k + 100, 0:3]) < 1.0)


# ----------------------------------------------------------------------------- structure


def test_nominal_is_the_mechanization(world):
    """Without fixes the filter's nominal trajectory is the project's strapdown, to rounding,
    with a known calibration (``errors``) removed exactly as ``correct_imu`` does."""
    initial, imu, gps, _, _ = make_run(world, 2)
    calibration = pj.SensorErrors.zeros()._replace(
        gyro_bias=jnp.array([1e-4, 2e-4, -1e-4]),
        accel_bias=jnp.array([0.01, 0.0, -0.02]),
        gyro_scale=jnp.array([1e-3, -2e-3, 5e-4]),
        accel_misalign=jnp.full((3, 3), 1e-3),
    )
    imu = pj.apply_sensor_errors(imu, calibration)
    gps = gps._replace(t=jnp.full_like(gps.t, jnp.nan))
    result, smooth = run_single(initial, imu, gps, calibration)
    ins = pj.mechanize(initial, imu, calibration, method="sequential")
    R_M, _ = pj.radii(ins.lat_rad)
    assert float(jnp.max(jnp.abs(result.nav.lat_rad - ins.lat_rad) * R_M)) < 1e-6
    assert float(jnp.max(jnp.abs(result.nav.v_n - ins.v_n))) < 1e-9
    assert float(jnp.max(jnp.abs(result.nav.q_nb - ins.q_nb))) < 1e-12
    np.testing.assert_array_equal(result.gyro_bias[-1], calibration.gyro_bias)
    assert not bool(result.updates.applied.any())
    # Nothing to smooth with: the smoother returns the filter's solution.
    assert float(jnp.max(jnp.abs(smooth.correction))) < 1e-9


def test_position_only_fixes(world):
    """Fixes without velocity (``v_n = nan``) update the position alone, per-axis sigmas."""
    initial, imu, gps, _, _ = make_run(world, 5)
    gps = gps._replace(v_n=jnp.full_like(gps.v_n, jnp.nan))
    result, _ = run_single(initial, imu, gps)
    fixes = result.fix_updates
    np.testing.assert_array_equal(fixes.dof, np.tile([3, 0], (gps.t.shape[0], 1)))
    assert int(fixes.applied[:, 0].sum()) >= gps.t.shape[0] - 2
    assert not bool(fixes.applied[:, 1].any())
    # The vertical fix sigma (3 m) keeps the down sigma above the horizontal ones, and the
    # position still converges to well inside the fix noise (measured about 0.5 m).
    assert float(result.sigma[-1, 2]) > 1.2 * float(result.sigma[-1, 0])
    err = nav_error(world["truth"], result.nav)
    late = np.asarray(world["t"]) > 30.0
    assert np.all(np.sqrt(np.mean(err[late, 0:3] ** 2, axis=0)) < 0.5 * POS_SIGMA_M)


def test_error_dynamics_match_the_mechanization_jacobian(world):
    """Phi of one step against the autodiff Jacobian of the mechanization step, per block."""
    k = 4123  # 41.2 s: just after the shock, turning, 54 m/s
    rows = slice(k - 1, k + 2)
    ideal = world["ideal"]
    window = pj.Imu(world["t"][rows], ideal.dtheta_b[rows], ideal.dv_b[rows])
    nav = jax.tree.map(lambda x: x[k], world["truth"])

    @jax.jit
    def jacobians(nav, window):
        b_g, b_a = jnp.array([1e-4, -2e-4, 3e-4]), jnp.array([0.01, -0.02, 0.03])
        dt = window.t[2] - window.t[1]

        def propagate(state, bias_g, bias_a):
            corrected = window._replace(
                dtheta_b=window.dtheta_b + (b_g - bias_g) * dt,
                dv_b=window.dv_b + (b_a - bias_a) * dt,
            )
            return _step_forward(state, jax.tree.map(lambda x: x[1], step_inputs(corrected)))

        def error(a, b):
            R_M, R_N = pj.radii(b.lat_rad)
            dr = jnp.stack(
                [
                    (a.lat_rad - b.lat_rad) * (R_M + b.h_m),
                    (a.lon_rad - b.lon_rad) * (R_N + b.h_m) * jnp.cos(b.lat_rad),
                    b.h_m - a.h_m,
                ]
            )
            psi = pj.rotvec_from_quat(pj.quat_multiply(a.q_nb, pj.quat_conjugate(b.q_nb)))
            return jnp.concatenate([dr, a.v_n - b.v_n, psi])

        nominal = propagate(nav, b_g, b_a)

        def end_error(dx):
            s, bg, ba = inject(nav, b_g, b_a, dx)
            return jnp.concatenate([error(propagate(s, bg, ba), nominal), bg - b_g, ba - b_a])

        C = pj.dcm_from_quat(nav.q_nb)
        F = error_dynamics(nav, C @ (window.dv_b[2] / dt), C, NOISE)
        F_dt = F * dt
        Phi = jnp.eye(15) + F_dt + 0.5 * F_dt @ F_dt
        return jax.jacfwd(end_error)(jnp.zeros(15)), F, Phi, dt

    J, F, Phi, dt = (np.asarray(x) for x in jacobians(nav, window))
    # Per block, |J - Phi| / dt must be below 1e-3 of the block's largest rate plus 1e-6 /s,
    # which resolves the curvature terms of F_rr (1e-5 /s) and the vertical gravity gradient
    # (3e-6 /s). Where F has no direct term the mechanization's rotation within the step
    # couples the attitude and biases at order |f| dt / 2 (measured 2e-5, 2e-4 and 5e-6 /s):
    # 1e-3 there.
    loose = {(0, 2), (0, 3), (0, 4), (1, 3)}
    for i in range(3):
        for j in range(5):
            blk = (slice(3 * i, 3 * i + 3), slice(3 * j, 3 * j + 3))
            miss = np.max(np.abs(J[blk] - Phi[blk])) / dt
            tol = 1e-3 * np.max(np.abs(F[blk])) + (1e-3 if (i, j) in loose else 1e-6)
            assert miss < tol, (i, j, miss, tol)


def test_streaming_vmapped_equals_batch_loop(monte_carlo):
    """Three runs streamed chunk by chunk through ``vmap(filter_step)`` (one compilation, the
    last chunk padded) equal the batch filter run one by one, to rounding."""
    mc = monte_carlo
    runs = mc["runs"][:3]
    initial = _stack([run[0] for run in runs])
    state = jax.vmap(lambda s: filter_init(s, P0, NOISE, jnp.asarray(LEVER_ARM_B)))(initial)
    per_run = [list(iter_chunks(run[1], run[2], length=300, max_fixes=16)) for run in runs]
    step = jax.jit(jax.vmap(filter_step))
    rows = []
    for chunks in zip(*per_run, strict=True):
        imu_chunk, gps_chunk = (_stack([c[i] for c in chunks]) for i in range(2))
        state, out = step(state, imu_chunk, gps_chunk)
        valid = np.asarray(imu_chunk.valid[0])
        rows.append(jax.tree.map(lambda x, v=valid: np.asarray(x)[:, v], out))
    assert valid.sum() < valid.size  # the last chunk was padded
    assert step._cache_size() == 1
    stream = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *rows)
    batch = jax.tree.map(lambda x: np.asarray(x)[:3], mc["result"])
    R_M = 6.36e6
    assert np.max(np.abs(stream.nav.lat_rad - batch.nav.lat_rad[:, 1:]) * R_M) < 1e-7
    np.testing.assert_allclose(stream.nav.v_n, batch.nav.v_n[:, 1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(stream.sigma, batch.sigma[:, 1:], rtol=1e-9)
    np.testing.assert_array_equal(stream.updates.applied, batch.updates.applied[:, 1:])
    np.testing.assert_allclose(state.cov, batch.final.cov, rtol=1e-9, atol=1e-20)
    # Eight Monte Carlo data sets (and every other test's) ran through one compilation.
    assert TRACES["single"] == 1


def test_gradient_is_finite_and_matches_finite_differences(world):
    initial, imu, gps, _, _ = make_run(world, 4)
    n = 301  # 3 s, 15 fixes
    imu = jax.tree.map(lambda x: x[:n], imu)

    def loss(arw, v0, imu, gps):  # data as arguments, not baked-in constants
        noise = NOISE._replace(gyro_arw=arw)
        initial_v = initial._replace(v_n=v0)
        r = ekf_filter(initial_v, P0, imu, gps, noise, jnp.asarray(LEVER_ARM_B), chunk=64)
        return jnp.sum(r.sigma[:, 6:8]) * 1e3 + jnp.sum(r.nav.v_n[-1]) + jnp.sum(r.sigma[-1, :3])

    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    arw, v0 = jnp.asarray(NOISE.gyro_arw), initial.v_n
    value, (d_arw, d_v0) = value_and_grad(arw, v0, imu, gps)
    assert np.isfinite(float(value)) and np.isfinite(float(d_arw)) and np.all(np.isfinite(d_v0))
    assert float(d_arw) > 0.0  # more gyro noise, larger attitude sigma

    def f(*args):
        return float(value_and_grad(*args, imu, gps)[0])

    h = 1e-3 * float(arw)
    fd_arw = (f(arw + h, v0) - f(arw - h, v0)) / (2.0 * h)
    e = jnp.zeros(3).at[1].set(1e-4)
    fd_v = (f(arw, v0 + e) - f(arw, v0 - e)) / 2e-4
    assert abs(float(d_arw) - fd_arw) < 1e-5 * abs(fd_arw), (d_arw, fd_arw)
    assert abs(float(d_v0[1]) - fd_v) < 1e-5 * abs(fd_v) + 1e-9, (d_v0, fd_v)


# ----------------------------------------------------------------------------- inputs


def test_noise_from_datasheet_units():
    gm = NoiseSpec.from_datasheet(0.3, 6.0, 0.06, 0.1, 50.0, 80.0, bias_model="gauss_markov")
    assert gm.gyro_arw == pytest.approx(0.3 * math.pi / 180 / 60)  # 8.73e-5 rad/sqrt(s)
    assert gm.accel_vrw == pytest.approx(1e-3)
    assert gm.gyro_bias_sigma == pytest.approx(6.0 * math.pi / 180 / 3600)  # 2.91e-5 rad/s
    assert gm.accel_bias_sigma == pytest.approx(0.1e-3 * 9.80665)
    assert (gm.gyro_bias_tau_s, gm.accel_bias_tau_s) == (50.0, 80.0)
    rw = NoiseSpec.from_datasheet(0.3, 6.0, 0.06, 0.1, 50.0, 80.0)
    assert math.isinf(rw.gyro_bias_tau_s) and math.isinf(rw.accel_bias_tau_s)
    assert rw.gyro_bias_rw == pytest.approx(gm.gyro_bias_sigma * math.sqrt(2 / 50.0))
    # Same short-term bias growth: 2 sigma^2 / tau = rw^2.
    assert rw.accel_bias_rw**2 == pytest.approx(2 * gm.accel_bias_sigma**2 / 80.0)


def test_validation_names_the_problem(world):
    initial, imu, gps, _, _ = make_run(world, 0)
    validate_filter_inputs(initial, P0, imu, gps, LEVER_ARM_B)
    two = gps._replace(t=gps.t.at[11].set(gps.t[10] + 0.001))
    with pytest.raises(ValueError, match="rows 10 and 11 fall in the same IMU interval"):
        validate_filter_inputs(initial, P0, imu, two)
    with pytest.raises(ValueError, match="positive definite"):
        validate_filter_inputs(initial, P0.at[0, 0].set(-1.0), imu, gps)
    with pytest.raises(ValueError, match="pos_sigma_m must be > 0"):
        validate_filter_inputs(initial, P0, imu, gps._replace(pos_sigma_m=gps.pos_sigma_m * 0))


# ----------------------------------------------------------------------------- smoother form


def _reference_rts(result):
    """The Rauch-Tung-Striebel recursion the MBF smoother replaced (kept as the reference):
    ``A_k = P_k+ Phi^T (P_{k+1}-)^-1``, ``e_k = A_k (e_{k+1} + dx_{k+1})``, ``Ps_k = P_k+ +
    A_k (Ps_{k+1} - P_{k+1}-) A_k^T``, on the filter's own steps rerun from its start."""
    from pdpas_jax._estimation.step import _step

    steps = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), result.steps)
    start = jax.tree.map(lambda x: x[0], result.checkpoints)

    def forward(st, s):
        new, _, aux = _step(st, s)
        return new, (st.cov, aux.Phi, aux.P_pred, aux.dx)

    final, (P_b, Phi, P_p, dx) = jax.lax.scan(forward, start, steps)

    def backward(c, x):
        e, Ps = c
        P_b, Phi_k, P_p, dx_k, valid = x
        d = jax.lax.rsqrt(jnp.diagonal(P_p))
        A = (d[:, None] * jnp.linalg.solve(P_p * d[:, None] * d, d[:, None] * (Phi_k @ P_b))).T
        new = (A @ (e + dx_k), 0.5 * (P_b + A @ (Ps - P_p) @ A.T + (P_b + A @ (Ps - P_p) @ A.T).T))
        c = tuple(jnp.where(valid, a, b) for a, b in zip(new, c, strict=True))
        return c, c

    _, (e, Ps) = jax.lax.scan(
        backward, (jnp.zeros(15), final.cov), (P_b, Phi, P_p, dx, steps.valid), reverse=True
    )
    n = result.sigma.shape[0]
    e = jnp.concatenate([e[: n - 1], jnp.zeros((1, 15))])
    Ps = jnp.concatenate([Ps[: n - 1], final.cov[None]])
    return e, Ps


@pytest.mark.parametrize("case", ["outage", "gated", "position_only"])
def test_mbf_smoother_equals_rts(world, case):
    """The inverse-free MBF smoother reproduces the RTS recursion: fixes, a gated outlier, an
    outage and position-only fixes, in both store modes (measured: 1e-10 relative)."""
    if case == "outage":
        initial, imu, gps, _, _ = make_run(world, 0, OUTAGE_S)
    elif case == "gated":
        initial, imu, gps, _, _ = make_run(world, 1)
        R_M, _ = pj.radii(gps.lat_rad[150])
        gps = gps._replace(lat_rad=gps.lat_rad.at[150].add(40.0 / (R_M + gps.h_m[150])))
    else:
        initial, imu, gps, _, _ = make_run(world, 5)
        gps = gps._replace(v_n=jnp.full_like(gps.v_n, jnp.nan))
    n = 4001  # 40 s; the outage case from 50 s (the outage starts at 60 s)
    start = 5000 if case == "outage" else 0
    imu = jax.tree.map(lambda x: x[start : start + n], imu)
    if start:
        initial = jax.tree.map(lambda x: x[start], world["truth"])

    @jax.jit
    def run(initial, imu, gps):
        r = ekf_filter(initial, P0, imu, gps, NOISE, jnp.asarray(LEVER_ARM_B), store="full")
        return r, rts_smooth(r), rts_smooth(r, store="full"), _reference_rts(r)

    result, smooth, full, (e, Ps) = run(initial, imu, gps)
    if case == "gated":
        assert bool(result.fix_updates.rejected[150, 0])
    if case == "outage":
        assert not bool(result.updates.applied[1000:2000].any())
    sig_ref = np.sqrt(np.diagonal(np.asarray(Ps), axis1=1, axis2=2))
    np.testing.assert_allclose(smooth.sigma, sig_ref, rtol=1e-8)
    np.testing.assert_allclose(full.sigma, sig_ref, rtol=1e-8)
    np.testing.assert_allclose(smooth.sigma_rpy, full.sigma_rpy, rtol=1e-10)
    scale = np.max(np.abs(np.asarray(e)), axis=0) + 1e-300
    assert np.max(np.abs(np.asarray(smooth.correction) - e) / scale) < 1e-8
    cov_scale = np.sqrt(np.outer(sig_ref[0], sig_ref[0]))
    assert np.max(np.abs(np.asarray(full.cov) - Ps) / cov_scale) < 1e-8
    ref_nav, _, _ = jax.vmap(inject)(result.nav, result.gyro_bias, result.accel_bias, e)
    R_M = 6.36e6
    assert np.max(np.abs(np.asarray(smooth.nav.lat_rad - ref_nav.lat_rad)) * R_M) < 1e-6
    np.testing.assert_allclose(smooth.nav.v_n, ref_nav.v_n, rtol=0, atol=1e-9)


def test_covariance_steps_equal_their_textbook_forms():
    """The folded trapezoidal prior and the expanded Joseph update equal their direct forms."""
    from pdpas_jax._estimation.error_dynamics import process_noise_density, propagate_covariance
    from pdpas_jax._estimation.step import _masked_update

    rng = np.random.default_rng(3)
    A = rng.normal(size=(15, 15)) * np.geomspace(10.0, 1e-5, 15)
    P = jnp.asarray(A @ A.T + np.diag(np.geomspace(1.0, 1e-10, 15)))
    F = jnp.asarray(rng.normal(size=(15, 15)) * 0.1)
    C = pj.dcm_from_quat(pj.quat_from_rotvec(jnp.array([0.3, -0.2, 1.0])))
    Q_c = process_noise_density(C, NOISE)
    dt = 0.005
    Phi, P_pred = propagate_covariance(P, F, Q_c, dt)
    Q = 0.5 * (Phi @ Q_c @ Phi.T + Q_c) * dt
    scale = np.sqrt(np.outer(np.diagonal(P_pred), np.diagonal(P_pred)))
    assert np.max(np.abs(np.asarray(P_pred - (Phi @ P @ Phi.T + Q))) / scale) < 1e-13

    H = jnp.asarray(rng.normal(size=(3, 15)))
    sigma, active = jnp.array([2.0, 3.0, 0.5]), jnp.array([True, False, True])
    y = jnp.asarray(rng.normal(size=3))
    gate = jnp.full(4, jnp.inf)
    (P_new, dx), (info, blk) = _masked_update((P_pred, jnp.zeros(15)), (y, H, sigma, active), gate)
    Hm = jnp.where(active[:, None], H, 0.0)
    R = jnp.diag(jnp.where(active, sigma, 1.0) ** 2)
    K = P_pred @ Hm.T @ jnp.linalg.inv(Hm @ P_pred @ Hm.T + R)
    I_KH = jnp.eye(15) - K @ Hm
    joseph = I_KH @ P_pred @ I_KH.T + K @ R @ K.T
    scale = np.sqrt(np.outer(np.diagonal(joseph), np.diagonal(joseph)))
    assert np.max(np.abs(np.asarray(P_new - joseph)) / scale) < 1e-10
    np.testing.assert_allclose(blk.K, K, rtol=1e-9, atol=1e-15)
    assert bool(info.applied) and int(info.dof) == 2


def test_rpy_sigma_equals_the_jacobian_of_the_euler_angles():
    """``rpy_sigma`` (E^-1 from the DCM, no trigonometry) against the exact Jacobian of the
    Euler angles by the attitude error ``psi`` (``q_nb = exp(psi) q_nb_hat``), at attitudes up
    to 80 deg pitch."""
    from pdpas_jax._core.rotation import quat_from_rotvec, quat_multiply, rpy_from_quat
    from pdpas_jax._estimation.error_dynamics import rpy_sigma

    rpy = np.deg2rad([[10.0, -20.0, 135.0], [-170.0, 80.0, -60.0], [5.0, -75.0, 0.0]])
    A = np.random.default_rng(7).normal(size=(3, 3, 3)) * 1e-2
    P = A @ np.swapaxes(A, 1, 2)

    @jax.jit
    def both(rpy, P):
        q = jax.vmap(pj.quat_from_rpy)(rpy)
        angles = lambda psi, q: rpy_from_quat(quat_multiply(quat_from_rotvec(psi), q))  # noqa: E731
        J = jax.vmap(jax.jacfwd(angles), in_axes=(None, 0))(jnp.zeros(3), q)
        expected = jnp.sqrt(jnp.diagonal(J @ P @ jnp.swapaxes(J, 1, 2), axis1=1, axis2=2))
        return jax.vmap(rpy_sigma)(q, P), expected

    got, expected = both(jnp.asarray(rpy), jnp.asarray(P))
    np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_gate_quantiles_equal_scipys():
    """The gate's chi-square quantiles (closed form / Newton, no SciPy at run time) equal
    scipy.stats.chi2.ppf's formula, ``2 gammaincinv(dof / 2, p)``, to a few ulps."""
    from scipy.special import gammaincinv

    from pdpas_jax._estimation.step import DEFAULT_GATE_PROBABILITY, _chi2_ppf, _chi2_table

    for p in (0.5, 0.9, 0.99, DEFAULT_GATE_PROBABILITY, 1.0 - 1e-9, 1.0 - 1e-13):
        for dof in (1, 2, 3):
            want = 2.0 * float(gammaincinv(dof / 2.0, p))
            assert _chi2_ppf(p, dof) == pytest.approx(want, rel=1e-14, abs=0.0), (p, dof)
    table = np.asarray(_chi2_table(DEFAULT_GATE_PROBABILITY))
    assert table[0] == np.inf and table[3] == pytest.approx(21.1075134661604, rel=1e-12)
    with pytest.raises(ValueError, match="dof"):
        _chi2_ppf(0.9, 4)
