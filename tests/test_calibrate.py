"""``pdpas calibrate``'s pieces: combining runs, the unit file, applying a unit to a drop."""

import numpy as np
import pytest

import calibration as cal
from pdpas_jax import DropError
from pdpas_jax.app._unit import (
    UnitCalibration,
    apply_calibration,
    load_unit,
    unit_settings,
    unit_toml,
    write_unit,
)


def test_combine_runs_mean_spread_and_sigma():
    rng = np.random.default_rng(0)
    true, spread, own = 5.0, 2.0, 0.5
    runs = true + spread * rng.standard_normal((400, 3)) + own * rng.standard_normal((400, 3))
    c = cal.combine_runs(runs, np.full_like(runs, own))
    assert np.all(np.abs(c.mean - true) < 4 * c.sigma)
    # The random effect with the estimates' own scatter removed.
    assert np.all(np.abs(c.spread - spread) < 0.2)
    # The sigma of the mean follows the run-to-run scatter, not the (smaller) formal sigma.
    assert np.all(c.sigma > 1.5 * own / np.sqrt(400))
    assert c.runs == 400


def test_combine_with_prior_counts_the_drops_shared_prior_once():
    """Drops whose fits learnt nothing (posterior = the shared prior, the mean their noise)
    give the prior back, not prior / sqrt(R) about their noise; drops that learnt much give
    what combine_runs gives (the prior's share is then negligible)."""
    from pdpas_jax.app._calibrate import combine_with_prior

    p = 0.02
    rng = np.random.default_rng(1)
    nothing = combine_with_prior(0.01 * rng.standard_normal((4, 3)), np.full((4, 3), p), p)
    assert np.allclose(nothing.sigma, p, rtol=1e-3)
    assert np.all(np.abs(nothing.mean) < 1e-4), nothing.mean
    x = 0.005 + 1e-4 * rng.standard_normal((4, 3))
    learnt = combine_with_prior(x, np.full((4, 3), 1e-4), p)
    plain = cal.combine_runs(x, np.full((4, 3), 1e-4))
    np.testing.assert_allclose(learnt.mean, plain.mean, rtol=1e-4)
    np.testing.assert_allclose(learnt.sigma, plain.sigma, rtol=1e-4)


def test_combine_runs_agreeing_runs_have_no_spread_and_formal_sigma():
    c = cal.combine_runs([[1.0], [1.0], [1.0], [1.0]], [[0.1], [0.1], [0.1], [0.1]])
    assert c.spread[0] == 0.0
    assert np.isclose(c.sigma[0], 0.05)


def _unit():
    v = lambda *x: np.array(x, np.float64)  # noqa: E731
    return UnitCalibration(
        unit="u1", drops=["a", "b"], stationary_logs=[],
        gyro_turn_on=v(1e-4, -2e-4, 3e-4), gyro_turn_on_sigma=v(1e-5, 1e-5, 1e-5),
        gyro_turn_on_spread=v(2e-5, 2e-5, 2e-5),
        accel_turn_on=v(0.1, -0.05, 0.02), accel_turn_on_sigma=v(0.01, 0.01, 0.01),
        accel_turn_on_spread=v(0.02, 0.02, 0.02),
        gyro_white=v(1e-3, 1e-3, 1e-3), gyro_bias_instability=v(np.nan, np.nan, np.nan),
        accel_white=v(3e-3, 3e-3, 3e-3), accel_bias_instability=v(1e-3, 2e-3, 3e-3),
        gyro_scale=v(0.01, -0.005, 0.002), gyro_scale_sigma=v(1e-4, 1e-4, 1e-4),
        accel_scale=v(0.004, 0.01, -0.01), accel_scale_sigma=v(2e-4, 2e-4, 2e-4),
        fit={"drops": 2, "converged": [True, True], "seconds": 1.5},
    )  # fmt: skip


def test_unit_file_round_trip(tmp_path):
    u = _unit()
    path = write_unit(u, tmp_path / "u1.toml")
    back = load_unit(path)
    for name in ("gyro_turn_on", "accel_turn_on", "gyro_scale", "accel_scale", "accel_white"):
        np.testing.assert_allclose(getattr(back, name), getattr(u, name), rtol=1e-12)
    assert np.all(np.isnan(back.gyro_bias_instability))  # "not determined" survives
    assert back.drops == ["a", "b"] and back.fit["converged"] == [True, True]
    assert 'schema = "pdpas-unit/1"' in unit_toml(u)
    with pytest.raises(FileExistsError):
        write_unit(u, path)


def test_bad_unit_file_names_the_key(tmp_path):
    path = write_unit(_unit(), tmp_path / "u.toml")
    text = path.read_text().replace("scale_ppm = [4000.0", "scale_ppm = [1.0, 2.0]  # [4000.0")
    path.write_text(text)
    with pytest.raises(DropError, match="accel.scale_ppm"):
        load_unit(path)


def test_apply_calibration_keeps_the_vertical_bias_and_takes_the_units_horizontal():
    """On increments already corrected for the unit's scale factors, the span's vertical
    bias stays the drop's own; the horizontal bias is the unit's mean turn-on bias, with the
    unit's spread (and the mean's sigma) as its prior."""
    import jax.numpy as jnp

    import pdpas_jax as pj

    u = _unit()

    class S:
        stationary = (0.0, 10.0)

    class D:
        settings = S()

    up = np.array([0.0, 0.0, -1.0])
    base_errors = pj.SensorErrors.zeros()._replace(
        gyro_bias=jnp.asarray([1e-4, 2e-4, 3e-4]), accel_bias=jnp.asarray(up * 0.03)
    )
    base = (base_errors, (np.full(3, 1e-5), np.full(3, 0.03)), {})
    errors, (sig_g, sig_a) = apply_calibration(D(), u, base, up)
    a = np.asarray(errors.accel_bias)
    assert a[2] == pytest.approx(-0.03)
    np.testing.assert_allclose(a[:2], u.accel_turn_on[:2])
    np.testing.assert_allclose(np.asarray(errors.gyro_bias), [1e-4, 2e-4, 3e-4])
    assert np.all(np.asarray(errors.accel_scale) == 0.0)  # removed from the increments
    np.testing.assert_allclose(sig_a[:2], np.hypot(0.02, 0.01))
    assert sig_a[2] == pytest.approx(0.03)
    assert unit_settings(u)["accel_vrw_m_s_rt_h"] == pytest.approx(3e-3 * 60.0)
    assert "gyro_bias_instability_deg_h" not in unit_settings(u)  # not determined


def _motionless(rng, n: int, dt: float, gyro_rate):
    from pdpas_jax import Imu

    dv = np.array([0.0, 0.0, -9.8]) * dt + 0.02 * np.sqrt(dt) * rng.standard_normal((n, 3))
    return Imu(np.arange(n) * dt, gyro_rate * dt, dv)


def test_span_noise_reads_a_floor_only_where_it_stands_above_the_white_noise():
    """A short span of white noise has a lowest point too (its own scatter): no bias
    instability may be read from it (the datasheet stays). A Gauss-Markov bias well above the
    white line is read (as the flicker floor's convention does, ~0.56 of its sigma here)."""
    from pdpas_jax.app._calibrate import span_noise

    rng = np.random.default_rng(5)
    arw = 1e-3  # rad/sqrt(s)
    for n, dt in ((6000, 0.01), (400, 0.01)):
        white = arw / np.sqrt(dt) * rng.standard_normal((n, 3))
        g_white, g_floor, *_ = span_noise(_motionless(rng, n, dt, white))
        assert np.all(np.isnan(g_floor)), g_floor
        assert np.all(np.abs(g_white / arw - 1.0) < 0.2), g_white
    n, dt, tc, sigma = 30000, 0.02, 5.0, 5e-3
    a = np.exp(-dt / tc)
    drive = sigma * np.sqrt(1 - a * a) * rng.standard_normal((n, 3))
    bias = np.zeros((n, 3))
    for k in range(1, n):
        bias[k] = a * bias[k - 1] + drive[k]
    rate = arw / np.sqrt(dt) * rng.standard_normal((n, 3)) + bias
    _, g_floor, *_ = span_noise(_motionless(rng, n, dt, rate))
    assert np.all((g_floor > 0.3 * sigma) & (g_floor < 1.5 * sigma)), g_floor / sigma
