"""The run-in blend's Gaussian conditioning (``calibration/_runin.py``) against a Monte Carlo
of its own error model: fix-minus-bus differences of a receiver (white plus Gauss-Markov) and a
wandering bus (Gauss-Markov), the bus error at the last fix estimated from all of them.

Thresholds: the stated posterior sigma matches the Monte Carlo error RMS within 10 % (2000
draws: the RMS's own spread is ~1.6 %), and it beats both a straight line fitted to the
differences (the blend's first form) and the bus sample alone."""

import numpy as np

from calibration._runin import _conditioning_weights, _estimator_variance


def _draw(rng, t, sigma, tau, n_draws):
    """(n_draws, len(t)) first-order Gauss-Markov samples, started stationary."""
    out = np.empty((n_draws, t.size))
    out[:, 0] = rng.standard_normal(n_draws) * sigma
    a = np.exp(-np.diff(t) / tau)
    for k in range(1, t.size):
        out[:, k] = a[k - 1] * out[:, k - 1] + sigma * np.sqrt(1 - a[k - 1] ** 2) * (
            rng.standard_normal(n_draws)
        )
    return out


def test_conditioning_sigma_matches_its_monte_carlo_and_beats_the_line():
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 55.0, 0.2)  # a short drop's run-in at 5 Hz
    bus2, corr2, white2 = 1.5**2, 0.5**2, 1.0**2
    n_draws = 2000
    e_bus = _draw(rng, t, np.sqrt(bus2), 300.0, n_draws)
    e_gps = _draw(rng, t, np.sqrt(corr2), 60.0, n_draws)
    d = e_gps - e_bus + rng.standard_normal(e_bus.shape) * np.sqrt(white2)
    lag_d = np.abs(t[:, None] - t[None, :])
    lag_t = np.abs(t[-1] - t)
    a, var = _conditioning_weights(lag_d, lag_t, bus2, corr2, white2, 300.0, 60.0)
    err = d @ a - e_bus[:, -1]
    rms = float(np.sqrt(np.mean(err**2)))
    np.testing.assert_allclose(rms, np.sqrt(var), rtol=0.10)
    # The error variance of the weights under their own model is the posterior variance.
    np.testing.assert_allclose(
        _estimator_variance(a, lag_d, lag_t, bus2, corr2, white2, 300.0, 60.0), var, rtol=1e-9
    )
    X = np.stack([np.ones(t.size), t - t[-1]], -1)
    line = np.linalg.lstsq(X, d.T, rcond=None)[0][0]  # -e_bus(t) as the line reads it
    line_rms = float(np.sqrt(np.mean((line + e_bus[:, -1]) ** 2)))
    assert rms < 0.9 * line_rms, (rms, line_rms)
    assert rms < 0.5 * np.sqrt(bus2)
    # Under a bus error wandering 3 times faster than assumed the same weights err more, and
    # the variance of those weights under that model says so (what the stated sigma takes).
    fast = _estimator_variance(a, lag_d, lag_t, bus2, corr2, white2, 100.0, 60.0)
    assert fast > 1.1 * var
