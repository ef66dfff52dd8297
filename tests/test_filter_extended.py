"""The extended error state (21/27: scale factors, misalignment rotations) of
``_estimation/multirate.py``: its error-dynamics columns against the sensor model, the priors
by datasheet class, and the 1-step equality of the 15-state multi-rate form with ``step.py``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pdpas_jax._core.rotation import dcm_from_quat, quat_normalize
from pdpas_jax._estimation.multirate import (
    MIS_A,
    MIS_G,
    SCALE_A,
    SCALE_G,
    _correct,
    _F_weighted,
    _inputs_u,
)
from pdpas_jax._estimation.noise import (
    SENSOR_CLASSES,
    NoiseSpec,
    SensorPrior,
    extended_initial_covariance,
    inflate_bias_walk,
)

ATT, VEL = slice(6, 9), slice(3, 6)


@pytest.mark.parametrize(
    ("n", "nominal", "rtol"), [(21, 0.0, 1e-5), (27, 0.0, 1e-5), (27, 1e-3, 2e-2)]
)
def test_sensor_error_columns_match_the_sensor_model(n, nominal, rtol):
    """``C (w_true - w_hat)`` from the nominal correction equals ``F[att, extra] dx_extra``
    (and the same for the specific force), first order: exact to ``ds^2`` at a zero nominal
    estimate, to ``s_hat ds`` (a relative ``s_hat``) otherwise."""
    rng = np.random.default_rng(3)
    C = np.asarray(dcm_from_quat(quat_normalize(jnp.asarray(rng.normal(size=4)))))
    w_raw, f_raw = rng.normal(size=3) * 2.0, rng.normal(size=3) * 30.0
    s_hat, mu_hat = rng.normal(size=3) * nominal, rng.normal(size=3) * nominal
    ds, dmu = rng.normal(size=3) * 1e-6, rng.normal(size=3) * 1e-6
    eye, z = jnp.eye(3), jnp.zeros(3)
    w_hat = _correct(w_raw, z, 1.0, eye, s_hat, mu_hat)
    f_hat = _correct(f_raw, z, 1.0, eye, s_hat, mu_hat)
    if n == 21:
        dmu_used = np.zeros(3)
    else:
        dmu_used = dmu
    w_true = _correct(w_raw, z, 1.0, eye, s_hat + ds, mu_hat + dmu_used)
    f_true = _correct(f_raw, z, 1.0, eye, s_hat + ds, mu_hat + dmu_used)
    noise = NoiseSpec.from_datasheet(0.3, 5.0, 0.06, 0.1)
    u = _inputs_u(jnp.asarray(C), w_hat, f_hat, n)
    F = np.asarray(_F_weighted(0.6, 100.0, jnp.zeros(3), u, 1.0, noise, n))
    psi_dot = F[ATT, SCALE_G] @ ds
    v_dot = F[VEL, SCALE_A] @ ds
    if n == 27:
        psi_dot = psi_dot + F[ATT, MIS_G] @ dmu
        v_dot = v_dot + F[VEL, MIS_A] @ dmu
    np.testing.assert_allclose(psi_dot, C @ np.asarray(w_true - w_hat), rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(v_dot, C @ np.asarray(f_true - f_hat), rtol=rtol, atol=1e-12)


def test_priors_by_datasheet_class():
    assert SensorPrior.from_datasheet_class(0.01, 0.01).sensor_class == "navigation"
    assert SensorPrior.from_datasheet_class(0.5, 0.04).sensor_class == "high tactical"
    tac = SensorPrior.from_datasheet_class(5.0, 0.1)
    assert tac.sensor_class == "tactical MEMS" and tac.gyro_scale == 5e-3
    # The worse class of the two triads wins.
    assert SensorPrior.from_datasheet_class(5.0, 3.0).sensor_class == "consumer MEMS"
    assert SensorPrior.from_datasheet_class(100.0, 0.01).gyro_misalign_rad == 10e-3
    assert [c[3] for c in SENSOR_CLASSES] == sorted(c[3] for c in SENSOR_CLASSES)
    P = extended_initial_covariance(jnp.eye(15), tac, 27)
    assert P.shape == (27, 27)
    np.testing.assert_allclose(np.sqrt(np.diag(P)[15:18]), 5e-3)
    np.testing.assert_allclose(np.sqrt(np.diag(P)[21:27]), 2e-3)
    assert extended_initial_covariance(jnp.eye(15), tac, 21).shape == (21, 21)
    spec = NoiseSpec.from_datasheet(0.3, 5.0, 0.06, 0.1)
    assert float(inflate_bias_walk(spec).gyro_bias_rw) == pytest.approx(
        3 * float(spec.gyro_bias_rw)
    )


def test_decimation_one_transition_equals_step_py():
    """With one step per epoch, Phi is ``I + F dt + (F dt)^2 / 2`` (step.py's)."""
    from pdpas_jax._core.state import NavState
    from pdpas_jax._estimation.error_dynamics import error_dynamics
    from pdpas_jax._estimation.multirate import EpochData, _transition

    rng = np.random.default_rng(5)
    C = dcm_from_quat(quat_normalize(jnp.asarray(rng.normal(size=4))))
    f_b, dt = jnp.asarray(rng.normal(size=3) * 20), 0.005
    v = jnp.asarray([30.0, -4.0, 12.0])
    noise = NoiseSpec.from_datasheet(0.3, 5.0, 0.06, 0.1)
    nav = NavState(0.0, jnp.array([1.0, 0, 0, 0]), v, 0.6, 0.0, 1500.0)
    F = error_dynamics(nav, C @ f_b, C, noise)
    Phi_ref = np.eye(15) + F * dt + 0.5 * (F * dt) @ (F * dt)
    u = _inputs_u(C, jnp.zeros(3), f_b, 15) * dt
    z3, zb = jnp.zeros(3), jnp.zeros((2, 3), bool)
    e = EpochData(
        0.6,
        1500.0,
        v,
        C,
        jnp.asarray(dt),
        u,
        u * dt / 2,
        False,
        C,
        z3,
        0.6,
        0.0,
        jnp.zeros((2, 3)),
        jnp.ones((2, 3)),
        zb,
    )
    Phi, _ = _transition(e, noise, 15)
    np.testing.assert_allclose(np.asarray(Phi), Phi_ref, rtol=1e-12, atol=1e-15)
    jax.block_until_ready(Phi)


def test_structured_sandwiches_equal_dense_products():
    """``Phi P Phi^T`` and ``Phi^T L Phi`` from the 9 full rows of a 27-state epoch transition
    (``multirate._phi_sandwich`` / ``_phi_t_sandwich``) equal the dense products."""
    from pdpas_jax._estimation.multirate import (
        EpochData,
        _phi_sandwich,
        _phi_t_sandwich,
        _transition,
    )

    rng = np.random.default_rng(11)
    C = dcm_from_quat(quat_normalize(jnp.asarray(rng.normal(size=4))))
    w_b, f_b, T = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3) * 20), 0.05
    v = jnp.asarray([30.0, -4.0, 12.0])
    noise = NoiseSpec.from_datasheet(0.3, 5.0, 0.06, 0.1)
    u = _inputs_u(C, w_b, f_b, 27) * T
    zb = jnp.zeros((2, 3), bool)
    e = EpochData(0.6, 1500.0, v, C, jnp.asarray(T), u, u * T / 2, False, C, w_b, 0.6, 0.0,
                  jnp.zeros((2, 3)), jnp.ones((2, 3)), zb)  # fmt: skip
    Phi = np.asarray(jax.jit(lambda e: _transition(e, noise, 27)[0])(e))  # one compile
    assert np.all(Phi[9:, :9] == 0) and np.all(Phi[9:, 9:] == np.diag(np.diagonal(Phi)[9:]))
    A = rng.normal(size=(27, 27)) * np.logspace(-6, 2, 27)
    P = A @ A.T
    Phi_j, P_j = jnp.asarray(Phi), jnp.asarray(P)
    for got, dense in (
        (jax.jit(_phi_sandwich)(Phi_j, P_j), Phi @ P @ Phi.T),
        (jax.jit(_phi_t_sandwich)(Phi_j, P_j), Phi.T @ P @ Phi),
    ):
        d = np.sqrt(np.diagonal(dense))  # entries relative to their rows' and columns' scale
        np.testing.assert_allclose(np.asarray(got) / np.outer(d, d), dense / np.outer(d, d),
                                   rtol=0, atol=1e-12)  # fmt: skip
