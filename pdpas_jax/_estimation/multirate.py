"""Multi-rate error-state filter and smoother, with optional scale-factor and misalignment
states: the nominal trajectory at the IMU rate, the covariance at a lower rate.

Error state (truth minus nominal), ``n_error`` of 15, 21 or 27 components (static)::

    dx = [dr_n, dv_n, psi_n, db_g, db_a | ds_g, ds_a | dmu_g, dmu_a]

the 15 of ``error_dynamics.py``, then (21) the gyro and accelerometer scale-factor errors
(dimensionless, per axis) and (27) the misalignment of each triad as a small rotation vector
(rad). The sensor model behind the extra states, first order in the small quantities: the
rate and specific force are recovered from the measured (already calibrated, ``errors``) rate
``w~`` and bias ``b`` by::

    w_ib_b = (I - diag(s_g) - [mu_g x]) (w~ - b_g),    f_ib_b likewise with s_a, mu_a, b_a

The nominal state carries the estimates ``s^``, ``mu^`` and corrects every increment with them
before the mechanization step, as it does with the biases (closed loop: after an update the
estimated errors are added and reset). With ``w^`` the corrected nominal rate and ``f^`` the
corrected specific force, ``w - w^ = -db_g - diag(w^) ds_g + [w^ x] dmu_g`` (first order), so
the error dynamics of ``error_dynamics.py`` gain (Groves 2013, section 14.2.5 and Titterton
and Weston 2004, section 12.4, augmented sensor-error states; derived here for this
parametrisation)::

    d(psi)/dt += -C_nb diag(w^_b) ds_g + C_nb [w^_b x] dmu_g
    d(dv)/dt  += -C_nb diag(f^_b) ds_a + C_nb [f^_b x] dmu_a
    d(ds)/dt = w_s,   d(dmu)/dt = w_mu    (random constants plus an optional random walk)

and the antenna velocity row gains the lever-arm swing of the rate error,
``C_nb [l_b x] (diag(w^) ds_g - [w^ x] dmu_g)``. Observability (checked on simulated drops, see
``tests/test_filter_extended.py``): scale factors and misalignments act only through motion, so
in the aircraft's straight flight they keep their prior and are learnt only from the exit, the
opening shock (specific forces of several g) and the turns of the descent. An accelerometer
misalignment rotation acts on the velocity exactly like a tilt error while the specific force
is constant, and is separable only as the specific force changes direction. Unobservable
components keep their prior covariance, which is what makes the outage covariance honest: the
smoother then weighs the start, the outage and the descent by their true uncertainty.

Multi-rate covariance (issue 14). Within an *epoch* of ``decimation`` IMU steps the nominal
state runs step by step (the same mechanization step as ``step.py``), while the covariance is
propagated once per epoch with the transition accumulated over its steps. ``F`` is affine in
the per-step inputs ``u = (f_n, C_nb, C_nb diag(w), C_nb [w x], C_nb diag(f), C_nb [f x])`` at
a fixed Earth state (latitude, height, velocity: the slowly varying terms, taken at the epoch's
start), ``F(u) = A + B u``. The epoch accumulates ``M1 = sum_k F_k dt_k`` and the
time-weighted ``N = sum_k F_k dt_k tau_k`` (``tau_k`` the step's midpoint from the epoch's
start), only sums of ``u``: about 100 numbers per step instead of a 27x27 product. Then::

    Phi = I + M1 + M1^2 / 2,   with the position rows  Phi_r += T M1_v / 2 - N_v

The position rows are exact to second order in the step (``F_rv = I``: the position error is
the integral of the velocity error, whose weight within the epoch is ``T - tau_k``); the rest
is the second-order expansion of ``exp(F_mean T)``, whose neglected terms are the commutators of
``F`` within an epoch (second order in ``|w| T`` times the second-order terms). With
``decimation = 1``, ``Phi`` and the trapezoidal prior ``Phi (P + Q_c T/2) Phi^T + Q_c T/2``
equal ``step.py``'s. ``Q_c`` is taken at the epoch's start attitude (identical for the
isotropic noise of a datasheet).

Extra process noise (``process_extra``). Over a bridged IMU gap (a logger dropout filled with
constant-rate increments) the increments are a guess whose error the data layer measures; the
application passes it as per-step variance on the error state's diagonal, summed over the
epoch and added, like ``Q_c``, half before and half after the transition. The smoother
recomputes the epoch covariances from the same :class:`EpochData`, so it weighs the fixes on
either side of a gap by that error.

GPS fixes. A fix is placed on its IMU step as in ``step.py`` (shifted by the nominal motion to
the step's end) and its innovation is formed with the nominal state of that step; the update
is applied at the epoch's end, with the error at the fix time related to the one at the epoch's
end by the epoch's averaged dynamics, ``dx(t_f) = (I - F_mean (t_end - t_f)) dx(t_end)``, so
``H_eff = H (I - F_mean dt_f)``. At most one fix per epoch (choose the decimation so that the
epoch is no longer than the fix interval; a second fix in an epoch is dropped, the earlier
one kept; :func:`max_decimation` gives the largest safe value).

Smoother: the modified Bryson-Frazier recursion of ``smoother.py`` over epochs. Per sample,
the smoothed correction is interpolated linearly in time between the epoch's start (the
smoothed error of the filtered, corrected nominal) and its end before the update (that error
plus the filter's correction ``dx``, relative to the same continuous nominal within the
epoch); the smoothed covariance between the epochs' nodes (a constant offset does not change
a covariance): the variances by a cubic Hermite in time (Bessel slopes),
the attitude block linearly (linear interpolation of a variance misses its curvature: 1.95 %
of a velocity sigma mid-epoch at 20 Hz, 1.00 % cubic). The correction varies over an epoch
(20-100 ms) by the error rates times the epoch: under a millimetre for the position at these rates.

Cost (issue 14; XLA on CPU runs a loop body as one kernel per fused group of small ops, so
the count of ops per iteration is the cost): within an epoch only the mechanization step runs
in the inner ``lax.scan``; the corrected increments, coning and sculling, and the sums of
``F``'s inputs are vector operations over the epoch's ``K`` steps. ``Phi`` has 9 full rows
(the sensor-error rows are diagonal), so ``Phi P Phi^T`` and the smoother's
``Phi^T Lambda Phi`` are products with those rows only. The smoother computes a chunk's
transitions and fix rows for all its epochs at once, and per-sample outputs come from
per-epoch values by broadcasting over ``(epochs, K)``. The sums over an epoch's steps are
fixed pairwise trees of elementwise adds and its 3x3 matrix-vector products explicit products
(``_sum_steps``, ``_mat_vec``), not ``reduce`` or ``dot``: XLA lowers those differently in
different programs (a campaign sharded over two CPU devices got other last bits than one
device, which the smoother carried to 4e-8 of a sigma), elementwise arithmetic it does not.

Memory: per epoch the filter keeps the accumulated sums and the fix's update inputs (about 170
float64 for 27 states, 60 for 15), plus per-sample outputs; the smoother recomputes the epoch
covariances from chunk checkpoints, like ``smoother.py``.
"""

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._core.imu import SensorErrors
from .._core.rotation import dcm_from_quat, skew
from .._core.state import Imu, NavState
from .._core.strapdown import StepInputs, _step_forward
from .error_dynamics import (
    ACCEL_BIAS,
    ATT,
    POS,
    VEL,
    _safe_sqrt,
    _sym,
    error_dynamics,
    inject,
    process_noise_density,
    rpy_sigma,
)
from .gps import (
    GpsFixes,
    antenna_offset_n,
    antenna_rows,
    antenna_velocity_n,
    body_rate_eb,
    position_difference_n,
)
from .noise import NoiseSpec
from .step import DEFAULT_GATE_PROBABILITY, StepData, UpdateInfo, _masked_update, place_fixes
from .streaming import filter_init

SCALE_G, SCALE_A, MIS_G, MIS_A = (slice(15 + 3 * i, 18 + 3 * i) for i in range(4))
N_ERROR_CHOICES = (15, 21, 27)
EXTENDED_STATE = (
    "gyro_scale_x",
    "gyro_scale_y",
    "gyro_scale_z",
    "accel_scale_x",
    "accel_scale_y",
    "accel_scale_z",
    "gyro_misalign_x_rad",
    "gyro_misalign_y_rad",
    "gyro_misalign_z_rad",
    "accel_misalign_x_rad",
    "accel_misalign_y_rad",
    "accel_misalign_z_rad",
)


class SensorRandomWalk(NamedTuple):
    """Random-walk densities of the extra states (per sqrt(s)); zero: random constants."""

    gyro_scale: Array = 0.0
    accel_scale: Array = 0.0
    gyro_misalign: Array = 0.0
    accel_misalign: Array = 0.0


class MRParams(NamedTuple):
    noise: NoiseSpec
    sensor_rw: SensorRandomWalk
    lever_arm_b: Array
    gyro_matrix_inv: Array
    accel_matrix_inv: Array
    gate_chi2: Array


class MRState(NamedTuple):
    """The multi-rate filter at an epoch boundary."""

    nav: NavState
    gyro_bias: Array  # (3,) rad/s
    accel_bias: Array  # (3,) m/s^2
    sensor: Array  # (12,) [s_g, s_a, mu_g, mu_a] estimates (zeros with 15 states)
    cov: Array  # (n, n)
    dtheta_prev: Array
    dv_prev: Array
    has_prev: Array
    params: MRParams


class EpochData(NamedTuple):
    """What the smoother needs to recompute an epoch's covariance step and update."""

    lat: Array  # () epoch-start latitude, rad
    h: Array  # () m
    v_n: Array  # (3,) m/s
    C0: Array  # (3, 3) epoch-start attitude (for Q_c)
    T: Array  # () s, sum of valid step lengths
    acc: Array  # (n_u,) sum of u dt
    acc_w: Array  # (n_u,) sum of u dt tau
    has_fix: Array  # () bool
    fix_C: Array  # (3, 3) nominal attitude at the fix step
    fix_w: Array  # (3,) rad/s corrected rate of the fix step
    fix_lat: Array  # ()
    fix_lag: Array  # () s, t_end - t_fix_step
    y: Array  # (2, 3) innovations (position, velocity)
    sigma: Array  # (2, 3)
    active: Array  # (2, 3) bool
    q_extra: Array = 0.0  # (n,) variance added over the epoch beyond Q_c (bridged IMU gaps)


class MRFilterResult(NamedTuple):
    nav: NavState  # (N,)
    gyro_bias: Array  # (N, 3)
    accel_bias: Array  # (N, 3)
    sensor: Array  # (N, 12)
    sigma: Array  # (N, n)
    sigma_rpy: Array  # (N, 3)
    updates: UpdateInfo  # (N, 2): at the epoch end where a fix was applied
    fix_index: Array  # (M,) sample of each fix's IMU step, -1 outside
    fix_updates: UpdateInfo  # (M, 2)
    final: MRState
    checkpoints: MRState  # (n_chunks,)
    epochs: EpochData  # (n_chunks, E)
    t: Array  # (N,) sample times
    decimation: int


class MRSmoothResult(NamedTuple):
    nav: NavState
    gyro_bias: Array
    accel_bias: Array
    sensor: Array  # (N, 12)
    sigma: Array  # (N, n)
    sigma_rpy: Array
    correction: Array | None  # (N, n)
    cov: None


# ------------------------------------------------------------------------- the model pieces


def _n_u(n: int) -> int:
    return 12 if n == 15 else 48


def _inputs_u(C: Array, w_b: Array, f_b: Array, n: int) -> Array:
    """Per-step input vector ``u`` of ``F`` (see the module docstring)."""
    f_n = _mat_vec(C, f_b)
    parts = [f_n, C.reshape(-1)]
    if n > 15:
        parts += [(C * w_b).reshape(-1), jnp.cross(C, w_b).reshape(-1)]
        parts += [(C * f_b).reshape(-1), jnp.cross(C, f_b).reshape(-1)]
    return jnp.concatenate(parts)


def _F_weighted(lat, h, v_n, u_sum: Array, weight: Array, noise: NoiseSpec, n: int) -> Array:
    """``sum_k F(u_k) w_k`` for weights summing to ``weight`` (``A weight + B u_sum``)."""
    nav = NavState(0.0, jnp.array([1.0, 0.0, 0.0, 0.0]), v_n, lat, 0.0, h)
    safe = jnp.where(weight > 0, weight, 1.0)
    F15 = error_dynamics(nav, u_sum[0:3] / safe, u_sum[3:12].reshape(3, 3) / safe, noise)
    F15 = jnp.where(weight > 0, F15 * weight, 0.0)
    if n == 15:
        return F15
    F = jnp.zeros((n, n)).at[:15, :15].set(F15)
    blk = lambda i: u_sum[12 + 9 * i : 21 + 9 * i].reshape(3, 3)  # noqa: E731
    F = F.at[ATT, SCALE_G].set(-blk(0)).at[VEL, SCALE_A].set(-blk(2))
    if n == 27:
        # C [w x] has rows cross(C_i, w) - (C [w x])_{i,:} = C_i [w x] = (C_i x w)^T.
        F = F.at[ATT, MIS_G].set(blk(1)).at[VEL, MIS_A].set(blk(3))
    return F


def _transition(e: EpochData, noise: NoiseSpec, n: int):
    """``(Phi, F_mean)`` of one epoch (module docstring). The position rows' correction
    ``T M1_v / 2 - N_v`` is ``B_v (T acc / 2 - acc_w)``: the input-free part ``A`` of ``F``
    cancels (its weights sum to ``T^2 / 2`` in both), so ``F`` is evaluated once."""
    M1 = _F_weighted(e.lat, e.h, e.v_n, e.acc, e.T, noise, n)
    # M1 @ M1 with the structure of F (``_phi_sandwich``): the rows past the first 9 diagonal.
    m = jnp.diagonal(M1)[_NAV:]
    M1_sq = jnp.concatenate([M1[:_NAV] @ M1, m[:, None] * M1[_NAV:]])
    Phi = jnp.eye(n) + M1 + 0.5 * M1_sq
    Phi = Phi.at[POS].add(_input_rows_v(0.5 * e.T * e.acc - e.acc_w, n))
    safe_T = jnp.where(e.T > 0, e.T, 1.0)
    return Phi, M1 / safe_T


# The rows of ``F`` (and so of ``Phi``) past the first 9 (position, velocity, attitude) are
# diagonal: the biases are Gauss-Markov, the scale factors and misalignments random constants.
_NAV = 9


def _phi_sandwich(Phi: Array, X: Array) -> Array:
    """``Phi X Phi^T`` for a symmetric ``X`` with ``Phi[9:, :9] = 0`` and ``Phi[9:, 9:]``
    diagonal (``_NAV``): products with the 9 full rows only (4.5x fewer multiplications at 27
    states, 2x at 15), the sensor-error block scaled elementwise."""
    A, d = Phi[:_NAV], jnp.diagonal(Phi)[_NAV:]
    T = A @ X  # (9, n)
    top_right = T[:, _NAV:] * d
    return jnp.block(
        [[T @ A.T, top_right], [top_right.T, X[_NAV:, _NAV:] * d[:, None] * d[None, :]]]
    )


def _phi_t_sandwich(Phi: Array, L: Array) -> Array:
    """``Phi^T L Phi`` for a symmetric ``L`` (the smoother's information matrix), with the
    structure of :func:`_phi_sandwich`."""
    A, d = Phi[:_NAV], jnp.diagonal(Phi)[_NAV:]
    W = L[:, :_NAV] @ A
    W = W.at[:, _NAV:].add(L[:, _NAV:] * d)  # L Phi
    out = A.T @ W[:_NAV]
    return out.at[_NAV:].add(d[:, None] * W[_NAV:])


def _input_rows_v(d: Array, n: int) -> Array:
    """The velocity rows (3, n) of the input part ``B u`` of ``F`` for an input sum ``d``
    (``error_dynamics``' ``-[f_n x]`` and ``-C_nb`` columns, and the extra states')."""
    rows = jnp.zeros((3, n)).at[:, ATT].set(-skew(d[0:3]))
    rows = rows.at[:, ACCEL_BIAS].set(-d[3:12].reshape(3, 3))
    if n > 15:
        rows = rows.at[:, SCALE_A].set(-d[30:39].reshape(3, 3))
    if n == 27:
        rows = rows.at[:, MIS_A].set(d[39:48].reshape(3, 3))
    return rows


def _process_noise(C0: Array, p: MRParams, n: int) -> Array:
    Q15 = process_noise_density(C0, p.noise)
    if n == 15:
        return Q15
    rw = p.sensor_rw
    d = jnp.concatenate(
        [jnp.broadcast_to(jnp.asarray(x, jnp.float64), (3,)) for x in rw][: (n - 15) // 3]
    )
    return jnp.zeros((n, n)).at[:15, :15].set(Q15).at[15:, 15:].set(jnp.diag(d**2))


def _fix_rows(e: EpochData, F_mean: Array, lever: Array, n: int):
    H_p15, H_v15 = antenna_rows(e.fix_C, e.fix_w, e.fix_lat, lever)
    H_p = jnp.zeros((3, n)).at[:, :15].set(H_p15)
    H_v = jnp.zeros((3, n)).at[:, :15].set(H_v15)
    if n > 15:
        Cl = e.fix_C @ skew(lever)
        H_v = H_v.at[:, SCALE_G].set(Cl * e.fix_w)
        if n == 27:
            H_v = H_v.at[:, MIS_G].set(-Cl @ skew(e.fix_w))
    H = jnp.stack([H_p, H_v])
    back = jnp.eye(n) - F_mean * e.fix_lag
    return jnp.einsum("bij,jk->bik", H, back)


class Blocks(NamedTuple):
    accept: Array  # (2,)
    H: Array  # (2, 3, n)
    S_inv: Array  # (2, 3, 3)
    K: Array  # (2, n, 3)
    y: Array  # (2, 3)


def _epoch_model(e: EpochData, p: MRParams, n: int, rows: bool = True):
    """What an epoch's covariance step needs that does not depend on the covariance:
    ``(Phi, Q_half, H)`` (vectorisable over epochs: the smoother computes a chunk's at once).
    ``rows=False``: ``H`` as a function, evaluated only in an epoch with a fix (the filter)."""
    Phi, F_mean = _transition(e, p.noise, n)
    Q_half = (0.5 * e.T) * _process_noise(e.C0, p, n)
    Q_half = Q_half + 0.5 * jnp.diag(jnp.broadcast_to(e.q_extra, (n,)))
    H = partial(_fix_rows, e, F_mean, p.lever_arm_b, n)
    return Phi, Q_half, H() if rows else H


def _epoch_step(P: Array, e: EpochData, model, p: MRParams, n: int):
    """One epoch's covariance step and (if a fix) its update from its ``_epoch_model``:
    ``(P_post, dx, info, blocks, P_pred)``."""
    Phi, Q_half, H = model
    P_pred = _sym(_phi_sandwich(Phi, P + Q_half) + Q_half)

    def fix():
        H_ = H() if callable(H) else H
        carry, out = (P_pred, jnp.zeros(n)), []
        for b in range(2):  # position, then velocity (unrolled: no inner loop)
            carry, o = _masked_update(
                carry, (e.y[b], H_[b], e.sigma[b], e.active[b]), gate_chi2=p.gate_chi2
            )
            out.append(o)
        (info, blk) = jax.tree.map(lambda *x: jnp.stack(x), *out)
        return carry[0], carry[1], info, Blocks(*blk)

    def no_fix():
        z2 = jnp.zeros(2, bool)
        info = UpdateInfo(z2, z2, jnp.zeros(2), jnp.zeros(2, jnp.int32))
        blk = Blocks(
            z2, jnp.zeros((2, 3, n)), jnp.zeros((2, 3, 3)), jnp.zeros((2, n, 3)), jnp.zeros((2, 3))
        )
        return P_pred, jnp.zeros(n), info, blk

    P_post, dx, info, blk = jax.lax.cond(e.has_fix, fix, no_fix)
    return P_post, dx, info, blk, P_pred


def _epoch_cov(P: Array, e: EpochData, p: MRParams, n: int):
    """One epoch's covariance step and (if a fix) its update: ``(P_post, dx, info, blocks,
    Phi, P_pred)``."""
    model = _epoch_model(e, p, n, rows=False)
    P_post, dx, info, blk, P_pred = _epoch_step(P, e, model, p, n)
    return P_post, dx, info, blk, model[0], P_pred


def _inject(nav: NavState, b_g, b_a, sensor, dx: Array, n: int):
    nav, b_g, b_a = inject(nav, b_g, b_a, dx)
    if n > 15:
        sensor = sensor.at[: n - 15].add(dx[15:])
    return nav, b_g, b_a, sensor


# ------------------------------------------------------------------------- the filter


def _mat_vec(M: Array, x: Array) -> Array:
    """``M @ x`` over the last axis of ``x`` ((..., 3)) for a (3, 3) ``M``, as explicit
    products and adds (a fixed order: a small ``dot`` is lowered in a way that depends on the
    program around it, see :func:`_sum_steps`)."""
    return x[..., 0:1] * M[:, 0] + x[..., 1:2] * M[:, 1] + x[..., 2:3] * M[:, 2]


def _correct(x: Array, bias: Array, dt, M_inv: Array, scale: Array, mis: Array) -> Array:
    """Increments ``x`` ((..., 3), over ``dt``) corrected by the bias and sensor estimates."""
    x0 = _mat_vec(M_inv, x - bias * dt)
    return x0 - scale * x0 - jnp.cross(mis, x0)


def _mechanize_step(nav: NavState, x):
    """The inner loop's only sequential work: one mechanization step (invalid: no change)."""
    inp, valid = x
    pred = _step_forward(nav, inp)
    new = jax.tree.map(lambda a, b: jnp.where(valid, a, b), pred, nav)
    return new, new


def _nominal_steps(state: "MRState", steps: StepData, n: int):
    """The nominal over one epoch's ``K`` steps and the sums of ``F``'s inputs.

    The biases and sensor-error estimates are constant within the epoch, so the corrected
    increments, their coning and sculling terms, and (after the loop, from the attitudes at
    the steps' starts) the inputs ``u`` of ``F`` and their sums are vector operations over the
    ``K`` steps; only the mechanization step itself runs in the inner ``lax.scan`` (the same
    ``_step_forward``, so the same nominal as one step at a time)."""
    p, nav0 = state.params, state.nav
    valid = steps.valid
    t_start = jnp.concatenate([nav0.t[None], steps.t[:-1]])
    dt = jnp.where(valid, steps.t - t_start, 1.0)
    sensor = state.sensor

    dt_col = dt[:, None]
    a = _correct(
        steps.dtheta_b, state.gyro_bias, dt_col, p.gyro_matrix_inv, sensor[0:3], sensor[6:9]
    )
    u = _correct(
        steps.dv_b, state.accel_bias, dt_col, p.accel_matrix_inv, sensor[3:6], sensor[9:12]
    )
    a_p = jnp.concatenate([jnp.where(state.has_prev, state.dtheta_prev, a[0])[None], a[:-1]])
    u_p = jnp.concatenate([jnp.where(state.has_prev, state.dv_prev, u[0])[None], u[:-1]])
    phi = a + jnp.cross(a_p, a) / 12.0
    dv = u + 0.5 * jnp.cross(a, u) + (jnp.cross(a_p, u) + jnp.cross(u_p, a)) / 12.0
    t_end = jnp.where(valid, steps.t, t_start + 1.0)
    inp = StepInputs(t_end - dt, t_end, dt, phi, dv)
    _, navs = jax.lax.scan(_mechanize_step, nav0, (inp, valid))
    # Per step: the nominal at its start, its corrected rate and specific force.
    first = lambda x0, xs: jnp.concatenate([x0[None], xs[:-1]])  # noqa: E731
    q_start = first(nav0.q_nb, navs.q_nb)
    v_start = first(nav0.v_n, navs.v_n)
    C = jax.vmap(dcm_from_quat)(q_start)
    inv_dt = (1.0 / dt)[:, None]
    w_b, f_b = a * inv_dt, u * inv_dt
    dt_eff = jnp.where(valid, dt, 0.0)
    tau = first(nav0.t, navs.t) + 0.5 * dt - nav0.t
    z = jax.vmap(partial(_inputs_u, n=n))(C, w_b, f_b) * dt_eff[:, None]
    acc, acc_w = _sum_steps(z), _sum_steps(z * tau[:, None])
    # The carried increments of the last valid step (coning and sculling of the next).
    last = jnp.max(jnp.where(valid, jnp.arange(valid.shape[0]), -1))
    any_valid = last >= 0
    a_last = jnp.where(any_valid, a[jnp.maximum(last, 0)], state.dtheta_prev)
    u_last = jnp.where(any_valid, u[jnp.maximum(last, 0)], state.dv_prev)
    has_prev = state.has_prev | any_valid
    return navs, v_start, w_b, acc, acc_w, (a_last, u_last, has_prev)


def _sum_steps(x: Array) -> Array:
    """The sum over axis 0 (an epoch's ``K`` steps) as a fixed pairwise tree of elementwise
    adds (zero-padded to a power of two). A ``reduce`` is not used: XLA on CPU vectorises it
    in an order that depends on the program around it (a campaign sharded over two devices
    summed otherwise than on one, and the smoother carried the last-bit difference to 4e-8
    of a sigma)."""
    k = x.shape[0]
    m = 1 << max(k - 1, 0).bit_length()
    if m > k:
        x = jnp.concatenate([x, jnp.zeros((m - k,) + x.shape[1:], x.dtype)])
    while x.shape[0] > 1:
        h = x.shape[0] // 2
        x = x[:h] + x[h:]
    return x[0]


def _fix_measurement(s: StepData, pred: NavState, v_start, C_pred, w_b, dt, lever):
    """Innovations of the fix of one step (as ``step._gps_update``) and their rows' presence."""
    from .step import _rows_present

    active_p = _rows_present(s.has_fix, s.fix_llh, s.fix_pos_sigma)
    llh = jnp.where(active_p, s.fix_llh, 0.0)
    dr_n = position_difference_n(llh, pred.lat_rad, pred.lon_rad, pred.h_m)
    y_p = dr_n + pred.v_n * s.fix_dt - antenna_offset_n(C_pred, lever)
    active_v = _rows_present(s.has_fix, s.fix_v_n, s.fix_vel_sigma)
    v_meas = jnp.where(active_v, s.fix_v_n, 0.0)
    v_ant = antenna_velocity_n(pred.v_n, C_pred, body_rate_eb(C_pred, w_b, pred.lat_rad), lever)
    y_v = v_meas + (pred.v_n - v_start) / dt * s.fix_dt - v_ant
    return (
        jnp.stack([y_p, y_v]),
        jnp.stack([s.fix_pos_sigma, s.fix_vel_sigma]),
        jnp.stack([active_p, active_v]),
    )


def _epoch(state: MRState, xs, n: int):
    """One epoch: nominal steps, then the covariance step and the update at its end. ``xs``:
    the epoch's steps and their extra process variance ((K, n) or None)."""
    steps, extra = xs
    p = state.params
    navs, v_start, w_b, acc, acc_w, (a_last, u_last, has_prev) = _nominal_steps(state, steps, n)
    nav_end = jax.tree.map(lambda x: x[-1], navs)
    T = _sum_steps(
        jnp.where(steps.valid, steps.t - jnp.concatenate([state.nav.t[None], steps.t[:-1]]), 0.0)
    )
    # The fix of the epoch (the last one if two: see the module docstring).
    idx = jnp.arange(steps.t.shape[0])
    j = jnp.max(jnp.where(steps.has_fix & steps.valid, idx, -1))
    has_fix = j >= 0
    jf = jnp.maximum(j, 0)
    s_f = jax.tree.map(lambda x: x[jf], steps)
    nav_f = jax.tree.map(lambda x: x[jf], navs)
    t_before = jnp.where(jf > 0, steps.t[jf - 1], state.nav.t)
    dt_f = jnp.where(s_f.valid, s_f.t - t_before, 1.0)
    C_f = dcm_from_quat(nav_f.q_nb)
    y, sig, active = _fix_measurement(
        s_f._replace(has_fix=has_fix), nav_f, v_start[jf], C_f, w_b[jf], dt_f, p.lever_arm_b
    )
    e = EpochData(
        lat=state.nav.lat_rad,
        h=state.nav.h_m,
        v_n=state.nav.v_n,
        C0=dcm_from_quat(state.nav.q_nb),
        T=T,
        acc=acc,
        acc_w=acc_w,
        has_fix=has_fix,
        fix_C=C_f,
        fix_w=w_b[jf],
        fix_lat=nav_f.lat_rad,
        fix_lag=nav_end.t - nav_f.t,
        y=y,
        sigma=sig,
        active=active,
        q_extra=(
            jnp.zeros(n)
            if extra is None
            else _sum_steps(jnp.where(steps.valid[:, None], extra, 0.0))
        ),
    )
    P_post, dx, info, _, _, P_pred = _epoch_cov(state.cov, e, p, n)
    nav_new, b_g, b_a, sensor = _inject(
        nav_end, state.gyro_bias, state.accel_bias, state.sensor, dx, n
    )
    new = MRState(nav_new, b_g, b_a, sensor, P_post, a_last, u_last, has_prev, p)
    # Per-sample outputs: the nominal within the epoch, the corrected state at its end.
    navs = jax.tree.map(lambda xs, x: xs.at[-1].set(x), navs, nav_new)
    post = (b_g, b_a, sensor)
    return new, (navs, e, info, jnp.diagonal(P_pred), jnp.diagonal(P_post), P_post[ATT, ATT], post)


def max_decimation(imu_t, gps_t, requested: int) -> int:
    """The largest decimation <= ``requested`` that puts at most one fix in every epoch
    (host side; epochs start at the record's first sample)."""
    t = np.asarray(imu_t)
    g = np.asarray(gps_t)
    g = g[np.isfinite(g) & (g > t[0]) & (g <= t[-1])]
    k = np.searchsorted(t, g, side="left") - 1  # step index 0.. of each fix
    for d in range(int(requested), 1, -1):
        e = k // d
        if not np.any(np.diff(e) == 0):
            return d
    return 1


def mr_filter(
    initial: NavState,
    initial_cov: Array,
    imu: Imu,
    gps: GpsFixes,
    noise: NoiseSpec,
    lever_arm_b: Array | None = None,
    *,
    errors: SensorErrors | None = None,
    sensor_rw: SensorRandomWalk | None = None,
    gate_probability: float | None = DEFAULT_GATE_PROBABILITY,
    decimation: int = 10,
    epochs_per_chunk: int = 32,
    process_extra: Array | None = None,
) -> MRFilterResult:
    """Multi-rate closed-loop error-state EKF (module docstring); pure, ``jit`` with
    ``gate_probability``, ``decimation``, ``epochs_per_chunk`` static.

    Args:
        initial: nominal state at ``imu.t[0]``.
        initial_cov: (n, n), n in (15, 21, 27) (the error-state size follows from it):
            the 15 of :func:`initial_covariance` then the extra states' priors
            (:func:`pdpas_jax._estimation.noise.extended_initial_covariance`).
        imu, gps, noise, lever_arm_b, errors, gate_probability: as :func:`ekf_filter`.
        sensor_rw: random-walk densities of the extra states (default zero).
        decimation: IMU steps per covariance epoch (1: the IMU-rate filter).
        epochs_per_chunk: epochs per checkpointed chunk (the smoother's recompute unit).
        process_extra: (N - 1, n) variance added to the error state's diagonal over each IMU
            step (step ``k`` ends at ``imu.t[k + 1]``), beyond the noise model's: the unknown
            motion over a bridged IMU gap (zero elsewhere). Added in the covariance epoch
            holding the step, half before and half after its transition, as ``Q_c``; the
            smoother sees it too. None: none (and nothing compiled for it).

    Returns:
        :class:`MRFilterResult`; feed it to :func:`mr_smooth`.
    """
    n = int(initial_cov.shape[0])
    if n not in N_ERROR_CHOICES:
        raise ValueError(f"initial_cov must be (n, n) with n in {N_ERROR_CHOICES}, got {n}")
    st15 = filter_init(
        initial,
        initial_cov[:15, :15],
        noise,
        lever_arm_b,
        errors=errors,
        gate_probability=gate_probability,
    )
    p = MRParams(
        st15.params.noise,
        SensorRandomWalk(*(jnp.asarray(x, jnp.float64) for x in (sensor_rw or SensorRandomWalk()))),
        st15.params.lever_arm_b,
        st15.params.gyro_matrix_inv,
        st15.params.accel_matrix_inv,
        st15.params.gate_chi2,
    )
    state = MRState(
        st15.nav._replace(t=imu.t[0]),
        st15.gyro_bias,
        st15.accel_bias,
        jnp.zeros(12),
        _sym(jnp.asarray(initial_cov, jnp.float64)),
        st15.dtheta_prev,
        st15.dv_prev,
        st15.has_prev,
        p,
    )
    n_steps = imu.t.shape[0] - 1
    K, E = int(decimation), int(epochs_per_chunk)
    chunk = K * E
    n_chunks = -(-n_steps // chunk)
    t_steps = imu.t[1:]
    fields, k = place_fixes(t_steps, imu.t[0], jnp.ones(n_steps, bool), gps)
    steps = StepData(
        t=t_steps,
        dtheta_b=imu.dtheta_b[1:],
        dv_b=imu.dv_b[1:],
        valid=jnp.ones(n_steps, bool),
        **fields,
    )
    pad = n_chunks * chunk - n_steps

    def pad_leaf(name, x):
        widths = [(0, pad)] + [(0, 0)] * (x.ndim - 1)
        x = jnp.pad(x, widths, mode="edge" if name == "t" else "constant")
        return x.reshape((n_chunks, E, K) + x.shape[1:])

    steps = StepData(*(pad_leaf(nm, x) for nm, x in zip(StepData._fields, steps, strict=True)))
    extra = None
    if process_extra is not None:
        extra = pad_leaf("process_extra", jnp.asarray(process_extra, jnp.float64))

    def run_chunk(st, chunk_xs):
        return jax.lax.scan(partial(_epoch, n=n), st, chunk_xs)

    run_chunk = jax.checkpoint(run_chunk)

    def outer(st, chunk_xs):
        new, out = run_chunk(st, chunk_xs)
        return new, (out, st)

    final, (outs, checkpoints) = jax.lax.scan(outer, state, (steps, extra))
    navs, epochs, info, var_pred, var_post, P_att, post = outs
    n_ep = n_chunks * E
    flat = lambda x: x.reshape((n_ep,) + x.shape[2:])  # noqa: E731
    var_pred, var_post, P_att = flat(var_pred), flat(var_post), flat(P_att)
    info, post = jax.tree.map(flat, info), jax.tree.map(flat, post)
    N = n_steps + 1
    # Per-sample values from per-epoch ones by broadcasting over (n_ep, K) (sample j K + r is
    # step r of epoch j; the last node appended), not by gathers over the samples.
    w, _ = _epoch_fractions(imu.t, K, n_ep)
    nav = jax.tree.map(
        lambda x0, xs: jnp.concatenate([x0[None], xs.reshape((-1,) + xs.shape[3:])[:n_steps]]),
        state.nav,
        navs,
    )
    # Sigma: the posterior at the nodes, the prior growth interpolated within an epoch.
    node_var = jnp.concatenate([jnp.diagonal(state.cov)[None], var_post])  # (n_ep + 1, n)
    wv = w[:, :, None]
    var = _to_samples((1 - wv) * node_var[:-1, None] + wv * var_pred[:, None], node_var[-1], N)
    P_att_nodes = jnp.concatenate([state.cov[ATT, ATT][None], P_att])
    sigma_rpy = jax.vmap(rpy_sigma)(nav.q_nb, _hold(P_att_nodes, K, N))
    # Sensor-error estimates change only at epoch ends: node i // K holds for sample i.
    nodes = jax.tree.map(
        lambda x0, xs: _hold(jnp.concatenate([x0[None], xs]), K, N),
        (state.gyro_bias, state.accel_bias, state.sensor),
        post,
    )
    end = jnp.arange(n_ep) * K + K
    ends_at = jnp.where(end - K < n_steps, jnp.minimum(end, n_steps), N)
    upd = jax.tree.map(
        lambda x: jnp.zeros((N,) + x.shape[1:], x.dtype).at[ends_at].set(x, mode="drop"), info
    )
    fix_index = jnp.where(k >= 0, k + 1, -1)
    ep_of_fix = jnp.where(k >= 0, k // K, 0)
    fix_updates = jax.tree.map(
        lambda x: jnp.where(
            (k >= 0).reshape((-1,) + (1,) * (x.ndim - 1)), x[ep_of_fix], jnp.zeros_like(x[:1])
        ),
        info,
    )
    return MRFilterResult(
        nav=nav,
        gyro_bias=nodes[0],
        accel_bias=nodes[1],
        sensor=nodes[2],
        sigma=_safe_sqrt(var),
        sigma_rpy=sigma_rpy,
        updates=upd,
        fix_index=fix_index,
        fix_updates=fix_updates,
        final=final,
        checkpoints=checkpoints,
        epochs=epochs,
        t=imu.t,
        decimation=K,
    )


def _epoch_fractions(t: Array, K: int, n_ep: int):
    """``(w, t_nodes)``: per epoch and step, the fraction of the epoch elapsed at the sample
    ``j K + r`` ((n_ep, K), 0 on the node; 0 over a padded epoch of zero length), and the
    node times (n_ep + 1,) (the record's last time past its end)."""
    tp = jnp.pad(t, (0, n_ep * K + 1 - t.shape[0]), mode="edge")
    t_nodes = tp[::K]
    span = (t_nodes[1:] - t_nodes[:-1])[:, None]
    ok = span > 0
    w = jnp.where(
        ok, (tp[:-1].reshape(n_ep, K) - t_nodes[:-1, None]) / jnp.where(ok, span, 1.0), 0.0
    )
    return w, t_nodes


def _to_samples(x: Array, last: Array, N: int) -> Array:
    """(n_ep, K, ...) per-step values and the last node's to the N samples."""
    return jnp.concatenate([x.reshape((-1,) + x.shape[2:]), last[None]])[:N]


def _hold(nodes: Array, K: int, N: int) -> Array:
    """Node values (n_ep + 1, ...) held over their epochs' samples."""
    x = jnp.broadcast_to(nodes[:-1, None], (nodes.shape[0] - 1, K) + nodes.shape[1:])
    return _to_samples(x, nodes[-1], N)


# ------------------------------------------------------------------------- the smoother


def _undo_updates(lam, Lam, blocks: Blocks):
    for b in (1, 0):
        H, S_inv, K, y = blocks.H[b], blocks.S_inv[b], blocks.K[b], blocks.y[b]
        G = Lam @ K
        HtG = H.T @ G.T
        lam_b = lam - H.T @ (K.T @ lam + S_inv @ y)
        Lam_b = Lam - HtG - HtG.T + H.T @ (K.T @ G + S_inv) @ H
        accept = blocks.accept[b]
        lam, Lam = jnp.where(accept, lam_b, lam), jnp.where(accept, _sym(Lam_b), Lam)
    return lam, Lam


def _smooth_chunk(carry, xs, p: MRParams, n: int):
    start, epochs = xs

    models = jax.vmap(lambda e: _epoch_model(e, p, n))(epochs)

    def forward(P, x):
        e, model = x
        P_post, dx, _, blk, _ = _epoch_step(P, e, model, p, n)
        return P_post, (P, blk, dx)

    _, (P_before, blk, dx) = jax.lax.scan(forward, start.cov, (epochs, models))
    Phi = models[0]

    def backward(c, x):
        lam, Lam = c
        P, Phi_k, b, has_fix = x
        lam, Lam = jax.lax.cond(has_fix, lambda: _undo_updates(lam, Lam, b), lambda: (lam, Lam))
        lam, Lam = Phi_k.T @ lam, _sym(_phi_t_sandwich(Phi_k, Lam))
        M = P @ Lam
        e = -P @ lam
        var = jnp.diagonal(P) - jnp.sum(M * P, axis=1)
        P_att = P[ATT, ATT] - M[ATT] @ P[:, ATT]
        return (lam, Lam), (e, var, P_att)

    carry, (e, var, P_att) = jax.lax.scan(
        backward, carry, (P_before, Phi, blk, epochs.has_fix), reverse=True
    )
    return carry, (e, var, P_att, dx)


def mr_smooth(result: MRFilterResult) -> MRSmoothResult:
    """Fixed-interval smoothing of an :func:`mr_filter` run (MBF over epochs, per-sample
    corrections interpolated within epochs; module docstring). The smoothed variance is the
    forward variance less the backward information's share (``diag(P) - diag(P Lam P)``), so its
    rounding error scales with the forward variance: in an outage, where that is ~1e4 times the
    smoothed, a last-bit change of the inputs moves a smoothed sigma by ~1e-8 of itself (far
    below anything physical). Pure; ``result.decimation``
    must be a Python int (``jit`` it with :func:`mr_filter`, or restore it inside the jitted
    function)."""
    final = result.final
    p, n = final.params, final.cov.shape[0]
    K = result.decimation
    if not isinstance(K, int):  # traced: mr_smooth jitted apart from mr_filter
        raise TypeError(
            "mr_smooth needs the filter's decimation as a Python int (it sets shapes): jit "
            "mr_filter and mr_smooth together, or pass result._replace(decimation=K)"
        )
    init = (jnp.zeros(n), jnp.zeros((n, n)))
    _, (e, var, P_att, dx) = jax.lax.scan(
        partial(_smooth_chunk, p=p, n=n), init, (result.checkpoints, result.epochs), reverse=True
    )
    n_ep = e.shape[0] * e.shape[1]
    flat = lambda x: x.reshape((n_ep,) + x.shape[2:])  # noqa: E731
    e, var, P_att, dx = flat(e), flat(var), flat(P_att), flat(dx)
    # Nodes: the smoothed error at each epoch's start (the posterior of the epoch before);
    # after the last epoch the filter's final state, with zero correction.
    e_nodes = jnp.concatenate([e, jnp.zeros((1, n))])
    var_nodes = jnp.concatenate([var, jnp.diagonal(final.cov)[None]])
    att_nodes = jnp.concatenate([P_att, final.cov[ATT, ATT][None]])
    N = result.t.shape[0]
    w, t_nodes = _epoch_fractions(result.t, K, n_ep)
    w = w[:, :, None]
    # Within epoch j: from e_j at its start to e_{j+1} + dx_j at its end (before the update).
    e_i = _to_samples(
        (1 - w) * e_nodes[:-1, None] + w * (e_nodes[1:] + dx)[:, None], e_nodes[-1], N
    )
    # The smoothed variance between nodes: cubic (the variance is smooth across a node, so
    # linear interpolation is off by its curvature: ~2 % of a velocity sigma at mid-epoch
    # after a fix in the canopy at 20 Hz). The attitude block (off-diagonal terms): linear.
    var_i = jnp.maximum(_to_samples(_cubic(var_nodes, t_nodes, w), var_nodes[-1], N), 0.0)
    w3 = w[..., None]
    att_i = _to_samples(
        (1 - w3) * att_nodes[:-1, None] + w3 * att_nodes[1:, None], att_nodes[-1], N
    )
    nav_s, b_g_s, b_a_s = jax.vmap(inject)(result.nav, result.gyro_bias, result.accel_bias, e_i)
    sensor_s = result.sensor.at[:, : n - 15].add(e_i[:, 15:]) if n > 15 else result.sensor
    return MRSmoothResult(
        nav=nav_s,
        gyro_bias=b_g_s,
        accel_bias=b_a_s,
        sensor=sensor_s,
        sigma=_safe_sqrt(var_i),
        sigma_rpy=jax.vmap(rpy_sigma)(nav_s.q_nb, att_i),
        correction=e_i,
        cov=None,
    )


def _cubic(y: Array, t: Array, w: Array) -> Array:
    """Piecewise-cubic Hermite interpolation of node values ``y`` (n_nodes, n) at times ``t``
    (n_nodes,): over interval ``j`` at the fractions ``w[j]`` ((n_nodes - 1, K, 1); its node
    value where ``w = 0``). Node slopes are those of the parabola through the node and its two
    neighbours (Bessel's; de Boor 2001, A Practical Guide to Splines, ch. IV), one-sided at
    the ends; intervals of zero length (padding) have zero secant. Not monotone-limited: the
    smoothed variance has its minimum between the nodes after a fix, where a limiter's zero
    slope would put it on the node (1.2 % instead of 1.0 % there)."""
    h = jnp.diff(t)
    ok = h > 0
    hb = jnp.where(ok, h, 1.0)[:, None]
    delta = jnp.where(ok[:, None], (y[1:] - y[:-1]) / hb, 0.0)  # (n_nodes - 1, n)
    h0, h1 = hb[:-1], hb[1:]
    inner = (delta[:-1] * h1 + delta[1:] * h0) / (h0 + h1)
    slope = jnp.concatenate([delta[:1], inner, delta[-1:]])  # (n_nodes, n)
    w2_, w3 = w * w, w * w * w
    hs0, hs1 = (hb * slope[:-1])[:, None], (hb * slope[1:])[:, None]
    return (
        (2 * w3 - 3 * w2_ + 1) * y[:-1, None]
        + (w3 - 2 * w2_ + w) * hs0
        + (3 * w2_ - 2 * w3) * y[1:, None]
        + (w3 - w2_) * hs1
    )
