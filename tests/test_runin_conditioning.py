"""The run-in blend's Gaussian conditioning (``calibration/_runin.py``) against a Monte Carlo
of its own error model: fix-minus-bus differences of a receiver (white plus Gauss-Markov) and a
wandering bus (Gauss-Markov), the bus error at the last fix estimated from all of them.

Thresholds: the stated posterior sigma matches the Monte Carlo error RMS within 10 % (2000
draws: the RMS's own spread is ~1.6 %), and it beats both a straight line fitted to the
differences (the blend's first form) and the bus sample alone."""

import numpy as np
from threadpoolctl import threadpool_limits

from calibration._runin import _blend_axis, _conditioning_weights, _estimator_variance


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


def test_correlation_times_from_a_long_run_in_give_a_sigma_the_worst_case_rule_overstates():
    """A 20-minute run-in (a fix every 6 s) whose receiver error decorrelates in 30 s against
    a bus wandering over 15 minutes (one of the sweep's pairs, not the nominal 300 / 60 s): the
    differences tell the times; the stated sigma is the error of the weights used under the
    true times to within 15 % (median), never below it; the worst case over the whole sweep
    (the rule without the likelihood) overstates it by 30 %."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 1200.0, 6.0)
    bus2, corr2, white2 = 2.0**2, 1.0**2, 0.3**2
    true_pair, nominal = (900.0, 30.0), (300.0, 60.0)
    grid = [(b, r) for b in (100.0, 300.0, 900.0) for r in (30.0, 60.0, 120.0)]
    n_draws = 30
    e_bus = _draw(rng, t, np.sqrt(bus2), true_pair[0], n_draws)
    e_gps = _draw(rng, t, np.sqrt(corr2), true_pair[1], n_draws)
    d = e_gps - e_bus + rng.standard_normal(e_bus.shape) * np.sqrt(white2)
    lag_d = np.abs(t[:, None] - t[None, :])
    lag_t = np.abs(t[-1] - t)
    memo: dict = {}
    with threadpool_limits(limits=1, user_api="blas"):
        a0, _ = _conditioning_weights(lag_d, lag_t, bus2, corr2, white2, *nominal, memo=memo)
        worst = max(
            _estimator_variance(a0, lag_d, lag_t, bus2, corr2, white2, *g, memo) for g in grid
        )
        true0 = _estimator_variance(a0, lag_d, lag_t, bus2, corr2, white2, *true_pair, memo)
        assert np.sqrt(worst / true0) > 1.25  # the worst-case rule: 30 % too wide
        ratios, kept_true = [], 0
        for j in range(n_draws):
            _, var, kept, pair = _blend_axis(
                d[j], lag_d, lag_t, bus2, corr2, white2, grid, nominal, memo
            )
            a, _ = _conditioning_weights(lag_d, lag_t, bus2, corr2, white2, *pair, memo=memo)
            true = _estimator_variance(a, lag_d, lag_t, bus2, corr2, white2, *true_pair, memo)
            ratios.append(np.sqrt(var / true))
            kept_true += true_pair in kept
    assert kept_true >= n_draws - 2, kept_true  # the 95 % region holds the truth
    assert min(ratios) >= 0.99, min(ratios)
    assert np.median(ratios) <= 1.15, np.median(ratios)
