"""The adapted outage model (``app/_outage.py``): the scale's search on a linear-Gaussian
start, where the smoother's start update has a closed form."""

import numpy as np

from pdpas_jax.app._outage import SCALE_BOUNDS, choose_outage_scale, scaled_noise, start_test
from pdpas_jax.app._sensor_model import NoiseSpec

P_PRIOR = np.array([0.5, 0.6, 1.2]) ** 2  # m^2: the start prior (a run-in blend's)


def _chosen(p_back_model: np.ndarray, p_back_true: np.ndarray, seed: int) -> float:
    """The scale chosen on one drawn drop: the start prior and the descent's estimate of the
    start carried back through the outage, ``x_b ~ N(x, p_back_true)``, which the model says
    has variance ``alpha * p_back_model``. The smoother's start is their variance-weighted
    mean; its move from the prior and its variance feed :func:`start_test`."""
    rng = np.random.default_rng(seed)
    d0 = rng.normal(size=3) * np.sqrt(P_PRIOR + p_back_true)  # x_b - x_p

    def evaluate(alpha):
        p_b = alpha * p_back_model
        move = P_PRIOR / (P_PRIOR + p_b) * d0
        smoothed = P_PRIOR * p_b / (P_PRIOR + p_b)
        return alpha, *start_test(move, P_PRIOR, smoothed)

    _, alpha, info = choose_outage_scale(evaluate, evaluate(1.0))
    assert info["scale"] == alpha and SCALE_BOUNDS[0] <= alpha <= SCALE_BOUNDS[1]
    return alpha


def test_scale_rises_when_the_sensor_wanders_more_than_its_spec():
    model = np.full(3, 0.3) ** 2
    chosen = np.array([_chosen(model, 30.0 * model, s) for s in range(40)])
    assert np.all(chosen >= 1.0)
    assert np.mean(chosen > 1.0) >= 0.6  # the 3-dof start test misses a third of the draws
    assert np.median(chosen) >= 4.0


def test_scale_falls_when_the_sensor_is_quieter_than_its_spec():
    # A quiet sensor shows only as a start that hardly moves, which a 3-dof test sees only when
    # the model's outage is far wider than the prior and the truth far narrower (measured:
    # 20x narrower, 68 % of the draws fall; 100x, all but a few).
    model = np.full(3, 8.0) ** 2
    chosen = np.array([_chosen(model, model / 100.0, s) for s in range(40)])
    assert np.all(chosen <= 1.0)
    assert np.mean(chosen < 1.0) >= 0.9


def test_datasheet_model_stands_when_it_is_honest():
    for model in (np.full(3, 0.3) ** 2, np.full(3, 2.0) ** 2):
        chosen = np.array([_chosen(model, model, s) for s in range(40)])
        assert np.mean(chosen == 1.0) >= 0.85


def test_scaled_noise_keeps_the_datasheet_model_at_one():
    noise = NoiseSpec.from_datasheet(0.3, 6.0, 0.06, 0.1)
    prior = np.arange(1.0, 13.0) * 1e-3
    same, walk = scaled_noise(noise, prior, 1.0)
    assert same == noise and not np.any(np.concatenate([np.asarray(w) for w in walk]))
    big, walk = scaled_noise(noise, prior, 9.0)
    assert np.isclose(big.gyro_bias_rw, 3.0 * noise.gyro_bias_rw)
    assert big.gyro_arw == noise.gyro_arw  # white noise left alone
    w = np.concatenate([np.asarray(x) for x in walk])
    # only the accelerometer scale factors walk: their prior over SENSOR_WALK_TIME_S at 2x
    assert np.all(w[[0, 1, 2, 6, 7, 8, 9, 10, 11]] == 0.0)
    np.testing.assert_allclose(w[3:6], prior[3:6] * np.sqrt(2.0 * 8.0 / 100.0))
