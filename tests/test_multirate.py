"""Multi-rate filter and smoother (``_estimation/multirate.py``) against the IMU-rate filter
(``ekf_filter`` + ``rts_smooth``) on one simulated drop, 15 states, and the 27-state form."""

import jax
import numpy as np
import pytest

import pdpas_jax as pj
from pdpas_jax._estimation.multirate import max_decimation, mr_filter, mr_smooth
from pdpas_jax._estimation.noise import SensorPrior, extended_initial_covariance
from pdpas_jax.app._best import best_inputs
from pdpas_jax.app._prepare import prepare_drop
from pdpas_jax.app._steps import StepLog


@pytest.fixture(scope="module")
def drop_inputs():
    sim = pj.simulate_drop("cds", "tactical", seed=1000, duration="short")
    prep = prepare_drop(sim.drop, StepLog(None))
    inp = best_inputs(sim.drop, prep.imu, prep.ic, prep.errors, prep.bias_sigma, prep.events)
    return sim, inp


def _ned(nav, n, origin):
    return np.asarray(pj.geodetic_to_ned(nav.lat_rad[:n], nav.lon_rad[:n], nav.h_m[:n], origin))


@jax.jit
def _reference(initial, cov0, imu, fixes, noise, lever, errors):
    f = pj.ekf_filter(initial, cov0, imu, fixes, noise, lever, errors=errors)
    return f, pj.rts_smooth(f)


@jax.jit
def _multirate(initial, cov0, imu, fixes, noise, lever, errors):
    f = mr_filter(initial, cov0, imu, fixes, noise, lever, errors=errors, decimation=10)
    return f, mr_smooth(f)


@pytest.fixture(scope="module")
def runs(drop_inputs):
    _, inp = drop_inputs
    args15 = (inp.initial, inp.cov0[:15, :15], inp.imu, inp.fixes, inp.noise, inp.lever)
    ref = _reference(*args15, inp.errors)
    mr = _multirate(*args15, inp.errors)
    return inp, ref, mr


def test_multirate_equals_imu_rate_filter(runs):
    inp, (f_ref, s_ref), (f_mr, s_mr) = runs
    n = inp.n
    origin = (float(s_ref.nav.lat_rad[0]), float(s_ref.nav.lon_rad[0]), float(s_ref.nav.h_m[0]))
    d = np.abs(_ned(s_mr.nav, n, origin) - _ned(s_ref.nav, n, origin))
    assert d.max() < 0.01  # measured 1.0 mm
    ratio = np.asarray(s_mr.sigma[:n]) / np.asarray(s_ref.sigma[:n])
    dev = np.abs(ratio - 1.0)
    assert dev[:, 0:3].max() < 0.01  # position sigma
    # every state, all but 0.1 % of samples: measured 0.42 % (0.92 % with linear interpolation)
    assert np.quantile(dev.max(axis=1), 0.999) < 0.01
    # measured 1.00 % (velocity sigma mid-epoch next to a fix in the canopy; 1.95 % with the
    # smoothed variance interpolated linearly between epochs)
    assert dev.max() < 0.015
    # The same fixes applied and gated.
    np.testing.assert_array_equal(
        np.asarray(f_mr.fix_updates.applied), np.asarray(f_ref.fix_updates.applied)
    )
    dyaw = np.abs(np.asarray(s_mr.nav.q_nb[:n]) - np.asarray(s_ref.nav.q_nb[:n]))
    assert dyaw.max() < 1e-5


def test_max_decimation_keeps_one_fix_per_epoch():
    t = np.arange(0, 10.0, 0.005)
    g = np.arange(0.101, 9.9, 0.2)  # 5 Hz: 40 IMU steps apart
    assert max_decimation(t, g, 10) == 10
    g2 = np.arange(0.101, 9.9, 0.03)  # 6 steps apart
    d = max_decimation(t, g2, 10)
    k = np.searchsorted(t, g2) - 1
    assert d <= 6 and not np.any(np.diff(k // d) == 0)


def test_extended_outage_covariance_is_larger_and_runs(drop_inputs, runs):
    """27 states with datasheet-class priors: the outage covariance grows beyond the 15-state
    one (the scale factors and misalignments act through the exit and the opening shock)."""
    sim, inp = drop_inputs
    _, _, (_, s15) = runs
    prior = SensorPrior.from_datasheet_class(5.1, 0.1)
    cov27 = extended_initial_covariance(inp.cov0[:15, :15], prior, 27)
    f27, s27 = _multirate(inp.initial, cov27, inp.imu, inp.fixes, inp.noise, inp.lever, inp.errors)
    n = inp.n
    t = np.asarray(inp.imu.t[:n])
    tr = sim.truth
    outage = (t > tr["t_exit"]) & (t < tr["t_gps_reacquired"])
    sig15 = np.asarray(s15.sigma[:n, 0:3])[outage]
    sig27 = np.asarray(s27.sigma[:n, 0:3])[outage]
    assert np.all(np.isfinite(sig27))
    assert np.median(sig27 / sig15) > 1.02  # measured 1.044 (tactical CDS, seed 1000)
    # The extra states keep their prior where unobservable and never grow past it.
    s_prior = np.asarray(prior.sigmas(27))
    assert np.all(np.asarray(s27.sigma[:n, 15:]) <= s_prior * 1.0001)


@jax.jit
def _multirate_extra(initial, cov0, imu, fixes, noise, lever, errors, extra):
    f = mr_filter(
        initial, cov0, imu, fixes, noise, lever, errors=errors, decimation=10, process_extra=extra
    )
    return f, mr_smooth(f)


def test_process_extra_grows_the_covariance_over_its_span_only(runs):
    """``process_extra`` (a bridged IMU gap's noise): zero changes nothing; over a span it
    grows the filter's attitude and velocity sigma there by what was added, and the smoother
    stays finite and no larger than the filter."""
    inp, _, (f_mr, s_mr) = runs
    n = inp.n
    args15 = (inp.initial, inp.cov0[:15, :15], inp.imu, inp.fixes, inp.noise, inp.lever)
    steps = inp.imu.t.shape[0] - 1
    zero = np.zeros((steps, 15))
    f0, s0 = _multirate_extra(*args15, inp.errors, zero)
    np.testing.assert_allclose(np.asarray(f0.sigma[:n]), np.asarray(f_mr.sigma[:n]), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(s0.nav.h_m[:n]), np.asarray(s_mr.nav.h_m[:n]), atol=1e-9)
    t = np.asarray(inp.imu.t)
    span = (t[1:] > t[0] + 20.0) & (t[1:] <= t[0] + 22.0)
    att, vel = 0.05, 0.5  # rad, m/s over the span
    extra = zero.copy()
    w = np.diff(t)[span] / 2.0
    extra[span, 6:9] = att**2 * w[:, None]
    extra[span, 3:6] = vel**2 * w[:, None]
    f1, s1 = _multirate_extra(*args15, inp.errors, extra)
    before = np.searchsorted(t, t[0] + 19.9)
    after = np.searchsorted(t, t[0] + 22.0)
    np.testing.assert_allclose(np.asarray(f1.sigma[before]), np.asarray(f0.sigma[before]))
    sig0, sig1 = np.asarray(f0.sigma[after]), np.asarray(f1.sigma[after])
    # at least what was added (in quadrature), less any fix applied at the end of the span
    assert np.all(sig1[6:9] ** 2 - sig0[6:9] ** 2 > 0.5 * att**2)
    assert np.all(sig1[6:9] ** 2 - sig0[6:9] ** 2 < 1.5 * att**2)
    assert np.all(sig1[3:6] > sig0[3:6])
    ss = np.asarray(s1.sigma[:n])
    assert np.all(np.isfinite(ss)) and np.all(ss <= np.asarray(f1.sigma[:n]) * 1.0001 + 1e-12)
