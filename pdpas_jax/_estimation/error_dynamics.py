"""The error state of the filter and its dynamics: ``F``, the process noise, the discrete
prior, and the closed-loop injection.

The filter (``step.py``) is an error-state (indirect) extended Kalman filter: strapdown INS
blended with GPS.

The filter carries a *nominal* navigation state, propagated by the project's own mechanization
step (`_core.strapdown._step_forward` after `_core.strapdown.step_inputs`
coning and sculling), so that the filter and the INS are the same physics, and a 15-component
*error state*, always defined as truth minus nominal::

    dx = [dr_n (3) m, dv_n (3) m/s, psi_n (3) rad, db_g (3) rad/s, db_a (3) m/s^2]

* ``dr_n``: position error in local-level NED metres, ``[(R_M + h) dlat, (R_N + h) cos(lat)
  dlon, -dh]``;
* ``dv_n``: NED velocity error;
* ``psi_n``: small-angle attitude error resolved in NED, ``C_nb = (I + [psi x]) C_nb_hat``
  (``q_nb = exp(psi) * q_nb_hat``);
* ``db_g``, ``db_a``: errors of the gyro and accelerometer bias estimates, body frame. The
  bias estimates are part of the nominal state and are removed from every increment before
  the mechanization step, ``dtheta - b_g dt`` and ``dv - b_a dt``.

Continuous-time error dynamics (the local-navigation-frame INS error model of Groves 2013,
section 14.2, and Titterton and Weston 2004, chapter 12, rewritten for a position error in NED
metres)::

    d(dr)/dt  = F_rr dr + dv
    d(dv)/dt  = [v x] (2 dw_ie + dw_en) - [(2 w_ie + w_en) x] dv - [f_n x] psi + dg
                - C_nb db_a - C_nb w_a
    d(psi)/dt = -[w_in x] psi - dw_in - C_nb db_g - C_nb w_g
    d(db)/dt  = -db / tau + w_b          (Gauss-Markov; tau = inf: random walk), per triad

with ``dw_ie``, ``dw_en`` the first-order changes of Earth and transport rate with position and
velocity error (the velocity term of the transport rate closes the 84-minute Schuler loop
``d2(psi_e)/dt2 = -(g / R) psi_e``), ``dg = [0, 0, 2 g / r dr_d]`` the vertical gravity gradient
(the vertical-channel instability) and ``F_rr`` the curvature terms of the position rates.
Radii-of-curvature derivatives and the latitude derivative of gravity (below 1e-8 /s^2 per m)
are neglected. The bias estimates are held constant between updates; the turn-on bias lives
in the initial covariance, the bias instability in the process noise: by default its
random-walk equivalent (``tau = inf``), optionally the Gauss-Markov decay (see
:class:`NoiseSpec` for why the default is the honest one when a turn-on bias is present).

Discretisation per IMU step of length ``dt`` (Groves 2013, chapter 3):
``Phi = I + F dt + (F dt)^2 / 2`` and ``Q = (Phi Q_c Phi^T + Q_c) dt / 2`` (trapezoidal), with
``F`` and the noise mapping evaluated at the step's start state, the same point where the
mechanization evaluates its Earth terms. The prior is computed as ``Phi (P + Q_c dt / 2)
Phi^T + Q_c dt / 2``, the same matrix with two 15x15 products instead of four; this keeps the
trapezoidal ``Q`` (rather than the first-order ``Q_c dt`` of Groves 2013, section 14.2.4) at no
extra cost, so the covariance is unchanged to rounding.
"""

import jax.numpy as jnp
from jax import Array

from .._core.earth import OMEGA_IE, earth_rate_n, gravity_n, radii, transport_rate_n
from .._core.rotation import quat_from_rotvec, quat_multiply, quat_normalize, skew
from .._core.state import NavState
from .noise import NoiseSpec, vec3

N_ERROR = 15
POS, VEL, ATT, GYRO_BIAS, ACCEL_BIAS = (slice(3 * i, 3 * i + 3) for i in range(5))
ERROR_STATE = (
    "n_m",
    "e_m",
    "d_m",
    "vn_m_s",
    "ve_m_s",
    "vd_m_s",
    "psi_n_rad",
    "psi_e_rad",
    "psi_d_rad",
    "gyro_bias_x_rad_s",
    "gyro_bias_y_rad_s",
    "gyro_bias_z_rad_s",
    "accel_bias_x_m_s2",
    "accel_bias_y_m_s2",
    "accel_bias_z_m_s2",
)


def _skew_mul(v: Array, M: Array) -> Array:
    """``skew(v) @ M`` for a (3,) vector and a (3, 3) matrix, row by row.

    Elementwise, so it fuses with the rest of ``F`` into one kernel (a 3x3 ``dot`` is a
    separate call that costs more than the arithmetic).
    """
    rows = (v[1] * M[2] - v[2] * M[1], v[2] * M[0] - v[0] * M[2], v[0] * M[1] - v[1] * M[0])
    return jnp.stack(rows)


def error_dynamics(nav: NavState, f_n: Array, C_nb: Array, noise: NoiseSpec) -> Array:
    """Continuous-time error-state matrix ``F`` (15, 15) at a nominal state.

    Args:
        nav: nominal state (its latitude, height and velocity are used).
        f_n: (3,) specific force resolved in NED, m/s^2.
        C_nb: (3, 3) nominal body-to-NED DCM.
        noise: bias correlation times.

    Returns:
        ``F`` with ``d(dx)/dt = F dx + G w`` (see the module docstring).
    """
    lat, h, v = nav.lat_rad, nav.h_m, nav.v_n
    sin_lat, cos_lat = jnp.sin(lat), jnp.cos(lat)
    tan_lat = sin_lat / cos_lat
    R_M, R_N = radii(lat)
    rm, rn = R_M + h, R_N + h
    vn, ve, vd = v[0], v[1], v[2]
    z = jnp.zeros_like(lat)
    w_ie = earth_rate_n(lat)
    w_en = transport_rate_n(lat, h, v)
    # Partial derivatives of Earth and transport rate by [dr_n, dr_e, dr_d] (m) and dv_n.
    c = OMEGA_IE / rm
    dwie_dr = jnp.array([[-c * sin_lat, z, z], [z, z, z], [-c * cos_lat, z, z]])
    dwen_dr = jnp.array(
        [
            [z, z, ve / rn**2],
            [z, z, -vn / rm**2],
            [-ve / (rn * cos_lat**2 * rm), z, -ve * tan_lat / rn**2],
        ]
    )
    dwen_dv = jnp.array([[z, 1.0 / rn, z], [-1.0 / rm, z, z], [z, -tan_lat / rn, z]])
    F_rr = jnp.array(
        [
            [-vd / rm, z, vn / rm],
            [ve * tan_lat / rm, -(vd / rn + vn * tan_lat / rm), ve / rn],
            [z, z, z],
        ]
    )
    g = gravity_n(lat, h)[2]
    r_geo = jnp.sqrt(R_M * R_N) + h
    gradient = jnp.array([[z, z, z], [z, z, z], [z, z, 2.0 * g / r_geo]])
    F_vr = _skew_mul(v, 2.0 * dwie_dr + dwen_dr) + gradient
    F_vv = -skew(2.0 * w_ie + w_en) + _skew_mul(v, dwen_dv)
    eye, zero = jnp.eye(3), jnp.zeros((3, 3))
    inv_tau_g = eye / vec3(noise.gyro_bias_tau_s)
    inv_tau_a = eye / vec3(noise.accel_bias_tau_s)
    return jnp.block(
        [
            [F_rr, eye, zero, zero, zero],
            [F_vr, F_vv, -skew(f_n), zero, -C_nb],
            [-(dwie_dr + dwen_dr), -dwen_dv, -skew(w_ie + w_en), -C_nb, zero],
            [zero, zero, zero, -inv_tau_g, zero],
            [zero, zero, zero, zero, -inv_tau_a],
        ]
    )


def process_noise_density(C_nb: Array, noise: NoiseSpec) -> Array:
    """Continuous-time process noise ``G Q_c G^T`` (15, 15), per second.

    The white noises of the gyros and accelerometers enter the attitude and velocity errors
    through ``C_nb``; the bias errors are driven by the Gauss-Markov ``2 sigma^2 / tau`` and
    the random-walk density squared.
    """

    def rotated(density):  # C diag(d^2) C^T, elementwise (see _skew_mul)
        return jnp.sum(C_nb[:, None, :] * (vec3(density) ** 2 * C_nb)[None, :, :], axis=-1)

    def bias(sigma, tau, rw):
        return jnp.diag(2.0 * vec3(sigma) ** 2 / vec3(tau) + vec3(rw) ** 2)

    zero = jnp.zeros((3, 3))
    b_g = bias(noise.gyro_bias_sigma, noise.gyro_bias_tau_s, noise.gyro_bias_rw)
    b_a = bias(noise.accel_bias_sigma, noise.accel_bias_tau_s, noise.accel_bias_rw)
    return jnp.block(
        [
            [zero, zero, zero, zero, zero],
            [zero, rotated(noise.accel_vrw), zero, zero, zero],
            [zero, zero, rotated(noise.gyro_arw), zero, zero],
            [zero, zero, zero, b_g, zero],
            [zero, zero, zero, zero, b_a],
        ]
    )


def _sym(P: Array) -> Array:
    return 0.5 * (P + jnp.swapaxes(P, -1, -2))


def _safe_sqrt(x: Array) -> Array:
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def inject(nav: NavState, gyro_bias: Array, accel_bias: Array, dx: Array):
    """Apply an error-state correction (truth minus nominal) to the nominal state.

    Returns:
        ``(nav, gyro_bias, accel_bias)`` corrected.
    """
    R_M, R_N = radii(nav.lat_rad)
    lat = nav.lat_rad + dx[0] / (R_M + nav.h_m)
    lon = nav.lon_rad + dx[1] / ((R_N + nav.h_m) * jnp.cos(nav.lat_rad))
    q = quat_normalize(quat_multiply(quat_from_rotvec(dx[ATT]), nav.q_nb))
    corrected = NavState(nav.t, q, nav.v_n + dx[VEL], lat, lon, nav.h_m - dx[2])
    return corrected, gyro_bias + dx[GYRO_BIAS], accel_bias + dx[ACCEL_BIAS]


def rpy_sigma(q_nb: Array, P_att: Array) -> Array:
    """1-sigma of roll, pitch and yaw from the covariance of ``psi`` (first order).

    A change of the Euler angles rotates the attitude, resolved in NED, by ``psi = E d(rpy)``
    with the columns of ``E`` the roll axis ``Rz Ry e_x``, the pitch axis ``Rz e_y`` and the
    yaw axis ``e_z``; ``cov(rpy) = E^-1 cov(psi) E^-T`` (singular at +-90 deg pitch), with
    ``E^-1 = [[cy/cp, sy/cp, 0], [-sy, cy, 0], [tp cy, tp sy, 1]]``.

    Args:
        q_nb: (4,) nominal attitude.
        P_att: (3, 3) covariance of psi, rad^2.

    Returns:
        (3,) rad.
    """
    # E^-1 from the first column of C_nb, [cp cy, cp sy, -sp], without trigonometry (vmapped
    # over every sample of a drop, the angles and their sines cost more than the rest).
    w, x, y, z = q_nb[0], q_nb[1], q_nb[2], q_nb[3]
    c00, c10, c20 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)
    cp2 = c00 * c00 + c10 * c10
    inv_cp2 = 1.0 / cp2
    inv_cp = jnp.sqrt(inv_cp2)
    rows = (
        (c00 * inv_cp2, c10 * inv_cp2, 0.0),  # cy / cp, sy / cp
        (-c10 * inv_cp, c00 * inv_cp, 0.0),  # -sy, cy
        (-c20 * c00 * inv_cp2, -c20 * c10 * inv_cp2, 1.0),  # tp cy, tp sy
    )
    # diag(E^-1 P E^-T) as explicit products and adds (a batched 3x3 ``dot`` is slow on CPU)
    P = P_att
    var = [
        a * a * P[0, 0]
        + b * b * P[1, 1]
        + c * c * P[2, 2]
        + a * b * (P[0, 1] + P[1, 0])
        + a * c * (P[0, 2] + P[2, 0])
        + b * c * (P[1, 2] + P[2, 1])
        for a, b, c in rows
    ]
    return _safe_sqrt(jnp.stack(var))


def propagate_covariance(P: Array, F: Array, Q_c: Array, dt: Array) -> tuple[Array, Array]:
    """``(Phi, P_pred)`` of one step: the second-order transition matrix and the prior.

    ``Phi = I + F dt + (F dt)^2 / 2`` and the trapezoidal ``Q = (Phi Q_c Phi^T + Q_c) dt / 2``,
    evaluated as ``Phi (P + Q_c dt / 2) Phi^T + Q_c dt / 2``: the same matrix (to rounding)
    with two 15x15 products instead of four.
    """
    F_dt = F * dt
    Phi = jnp.eye(N_ERROR) + F_dt + 0.5 * F_dt @ F_dt
    Q_half = (0.5 * dt) * Q_c
    return Phi, _sym(Phi @ (P + Q_half) @ Phi.T + Q_half)
