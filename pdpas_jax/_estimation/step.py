"""The filter step: propagation, the GPS update, the closed-loop reset, and the chunk scan.

GPS updates (loosely coupled position and velocity, Groves 2013, section 14.3; lever arm
``l_b``, antenna in body FRD): the antenna model of ``gps.py``, ``r_ant = r_imu + C_nb l_b``,
``v_ant = v_imu + C_nb (omega_eb_b x l_b)`` with ``omega_eb_b = omega_ib_b - C_bn omega_ie_n``.
Position and velocity are applied as two sequential updates (exact for their
block-diagonal noise), each in Joseph form (its expansion ``P - K H P - P H^T K^T + K S K^T``,
products with the 3 rows only) and each
gated by its normalised innovation squared against the chi-square quantile of probability
``gate_probability`` for the number of rows present (default 0.9999: a consistent filter loses
one good fix in ten thousand; ``chi2.ppf(0.9999, 3) = 21.1``). A fix that fails the gate is
reported in :class:`UpdateInfo` and not applied. A row whose value or sigma is not finite is
left out (a fix without velocity has ``v_n = nan``).

Fix timing: GPS times are not on the IMU grid. A fix at ``t_g`` is applied at the end ``t_k``
of the IMU interval ``(t_{k-1}, t_k]`` that contains it, after shifting the measurement to
``t_k`` with the nominal solution's own motion: position by ``v_n (t_k - t_g)``, velocity by
the nominal acceleration over the step times ``(t_k - t_g)``. The shift is at most one IMU
interval, so its error is that of the nominal velocity (acceleration) times at most ``dt``.
Fixes at or before the initial time, after the last sample, or with non-finite time are
ignored (non-finite times pad batches of different lengths). At most one fix per IMU interval
(checked by :func:`validate_filter_inputs`).

Closed loop: after the updates of a step the error estimate is injected into the nominal state
(position through the radii of curvature, velocity added, attitude ``q = exp(psi) * q``, biases
added) and reset to zero; the reset Jacobian ``I - [psi/2 x]`` of the attitude block is taken
as identity (its effect is second order in the correction).

Shape: one pure step function ``_step(state, step_data)`` run by ``lax.scan`` over chunks of a
fixed length; the batch filter :func:`ekf_filter` is an outer scan over chunks of that same
scan, and the streaming form :func:`filter_step` runs one chunk, so both are the same code.
Each chunk's starting state is stored as a checkpoint (a few kB), from which the smoother
(``smoother.py``) recomputes the per-step covariances, transition matrices and update
blocks one chunk at a time instead of storing 15x15 matrices for every sample; in reverse-mode
differentiation the chunk scan is rematerialised the same way (``jax.checkpoint``).
"""

import math
from functools import partial
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._core.rotation import dcm_from_quat
from .._core.state import Imu, NavState
from .._core.strapdown import _step_forward, step_inputs
from .error_dynamics import (
    ATT,
    N_ERROR,
    _safe_sqrt,
    _sym,
    error_dynamics,
    inject,
    process_noise_density,
    propagate_covariance,
    rpy_sigma,
)
from .gps import (
    GpsFixes,
    antenna_offset_n,
    antenna_rows,
    antenna_velocity_n,
    body_rate_eb,
    position_difference_n,
    sigma3,
)
from .noise import NoiseSpec

DEFAULT_GATE_PROBABILITY = 0.9999
Store = Literal["diag", "full"]


class FilterParams(NamedTuple):
    """Constants of one filter run (arrays, so a new run never recompiles)."""

    noise: NoiseSpec
    lever_arm_b: Array  # (3,) m, GPS antenna relative to the IMU, body FRD
    gyro_matrix_inv: Array  # (3, 3) inverse of the gyro scale/misalignment matrix
    accel_matrix_inv: Array  # (3, 3) inverse of the accel scale/misalignment matrix
    gate_chi2: Array  # (4,) NIS threshold for 0..3 measurement rows (inf: no gating)


class FilterState(NamedTuple):
    """The filter between two IMU samples: nominal state, covariance and what a step needs."""

    nav: NavState  # nominal (closed-loop corrected) navigation state at ``nav.t``
    gyro_bias: Array  # (3,) rad/s, body: bias estimate removed from the gyro increments
    accel_bias: Array  # (3,) m/s^2, body: bias estimate removed from the accel increments
    cov: Array  # (15, 15) error-state covariance (units of ERROR_STATE)
    dtheta_prev: Array  # (3,) rad: corrected increment of the last step (coning term)
    dv_prev: Array  # (3,) m/s: corrected increment of the last step (sculling term)
    has_prev: Array  # () bool: False until the first step (no coning/sculling then)
    params: FilterParams


class UpdateInfo(NamedTuple):
    """GPS update diagnostics; the last axis is ``[position, velocity]``."""

    applied: Array  # (..., 2) bool: an update passed the gate and was applied
    rejected: Array  # (..., 2) bool: a fix was present but failed the chi-square gate
    nis: Array  # (..., 2) normalised innovation squared (0 without a fix)
    dof: Array  # (..., 2) int32: measurement rows present (0 without a fix)


class FilterOutput(NamedTuple):
    """Per-sample output of the filter (leading axis: samples)."""

    nav: NavState  # filtered (a-posteriori) navigation state
    gyro_bias: Array  # (..., 3) rad/s, body
    accel_bias: Array  # (..., 3) m/s^2, body
    sigma: Array  # (..., 15) 1-sigma of the error state, order ERROR_STATE
    sigma_rpy: Array  # (..., 3) rad, 1-sigma of [roll, pitch, yaw] (from psi, first order)
    updates: UpdateInfo
    cov: Array | None  # (..., 15, 15) with ``store="full"``, else None


class StepData(NamedTuple):
    """Per-IMU-step inputs of the scan, GPS fixes already placed on their steps."""

    t: Array  # () s, end of the step
    dtheta_b: Array  # (3,) rad
    dv_b: Array  # (3,) m/s
    valid: Array  # () bool
    has_fix: Array  # () bool
    fix_dt: Array  # () s, t_k - t_gps >= 0
    fix_llh: Array  # (3,) [lat rad, lon rad, h m]
    fix_v_n: Array  # (3,) m/s
    fix_pos_sigma: Array  # (3,) m
    fix_vel_sigma: Array  # (3,) m/s


# ----------------------------------------------------------------------------- update


class UpdateBlocks(NamedTuple):
    """The GPS update blocks of one step, ``[position, velocity]`` (what the smoother needs).

    A block that was not applied (no fix, no rows, or gated out) has ``accept`` False; on
    steps without a fix everything is zero.
    """

    accept: Array  # (2,) bool
    H: Array  # (2, 3, 15) measurement matrices, inactive rows zero
    S_inv: Array  # (2, 3, 3) inverse innovation covariances
    K: Array  # (2, 15, 3) gains
    y: Array  # (2, 3) innovations, each relative to the estimate of the blocks before it


def _no_blocks() -> UpdateBlocks:
    return UpdateBlocks(
        jnp.zeros(2, bool),
        jnp.zeros((2, 3, N_ERROR)),
        jnp.zeros((2, 3, 3)),
        jnp.zeros((2, N_ERROR, 3)),
        jnp.zeros((2, 3)),
    )


def _inv_sym3(S: Array) -> Array:
    """Inverse of a symmetric positive-definite 3x3 matrix by its adjugate.

    Closed form rather than a general solve: the innovation covariance is well conditioned
    (it contains the measurement noise), and the form keeps the compiled step small.
    """
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 1], S[1, 2], S[2, 2]
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * C
    return jnp.array([[A, B, C], [B, D, E], [C, E, F]]) / det


def _masked_update(carry, block, gate_chi2):
    """One Joseph-form update with masked rows and chi-square gating (Bucy and Joseph 1968).

    Inactive rows get a zero row of ``H``, zero innovation and unit variance: their gain
    column is zero, so the update has one shape whatever rows are present. The innovation is
    taken relative to the error already estimated by an earlier block of the same step. The
    Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` is evaluated in its expansion
    ``P - K (H P) - (P H^T) K^T + K S K^T`` (the same for any gain, also symmetric), which
    needs products with the 3 measurement rows only, not two 15x15x15 ones.

    Returns:
        ``((P, dx), (info, block))`` for ``lax.scan``, ``block`` a row of :class:`UpdateBlocks`.
    """
    P, dx = carry
    y_raw, H, sigma, active = block
    y = jnp.where(active, y_raw - H @ dx, 0.0)
    H = jnp.where(active[:, None], H, 0.0)
    r = jnp.where(active, sigma, 1.0) ** 2
    PHt = P @ H.T
    S = H @ PHt + jnp.diag(r)
    S_inv = _inv_sym3(S)
    K = PHt @ S_inv
    nis = y @ S_inv @ y
    dof = jnp.sum(active).astype(jnp.int32)
    accept = (dof > 0) & (nis <= gate_chi2[dof])
    KHP = K @ PHt.T
    P_new = _sym(P - KHP - KHP.T + (K @ S) @ K.T)
    carry = (jnp.where(accept, P_new, P), jnp.where(accept, dx + K @ y, dx))
    info = UpdateInfo(accept, (dof > 0) & ~accept, jnp.where(dof > 0, nis, 0.0), dof)
    return carry, (info, UpdateBlocks(accept, H, S_inv, K, y))


def _rows_present(has_fix, z, sigma):
    return has_fix & jnp.isfinite(z) & jnp.isfinite(sigma) & (sigma > 0)


def _gps_update(pred: NavState, v_start, C_nb, omega_ib_b, dt, P, s: StepData, p: FilterParams):
    """Sequential position and velocity updates at the end of a step.

    Returns:
        ``(P, dx, info, blocks)``: covariance and error estimate after both blocks, the
        :class:`UpdateInfo` and the :class:`UpdateBlocks`.
    """
    lat, lever = pred.lat_rad, p.lever_arm_b
    H_p, H_v = antenna_rows(C_nb, omega_ib_b, lat, lever)

    active_p = _rows_present(s.has_fix, s.fix_llh, s.fix_pos_sigma)
    llh = jnp.where(active_p, s.fix_llh, 0.0)
    dr_n = position_difference_n(llh, lat, pred.lon_rad, pred.h_m)
    y_p = dr_n + pred.v_n * s.fix_dt - antenna_offset_n(C_nb, lever)

    active_v = _rows_present(s.has_fix, s.fix_v_n, s.fix_vel_sigma)
    v_meas = jnp.where(active_v, s.fix_v_n, 0.0)
    v_ant = antenna_velocity_n(pred.v_n, C_nb, body_rate_eb(C_nb, omega_ib_b, lat), lever)
    accel_n = (pred.v_n - v_start) / dt
    y_v = v_meas + accel_n * s.fix_dt - v_ant

    # Position, then velocity: one scan over the two blocks traces the update once.
    blocks = (
        jnp.stack([y_p, y_v]),
        jnp.stack([H_p, H_v]),
        jnp.stack([s.fix_pos_sigma, s.fix_vel_sigma]),
        jnp.stack([active_p, active_v]),
    )
    update = partial(_masked_update, gate_chi2=p.gate_chi2)
    (P, dx), (info, blocks) = jax.lax.scan(update, (P, jnp.zeros(N_ERROR)), blocks)
    return P, dx, info, blocks


# ----------------------------------------------------------------------------- step


class StepAux(NamedTuple):
    """What one step computed besides its new state (for the smoother; see ``_smoother.py``)."""

    Phi: Array  # (15, 15) transition matrix of the step
    P_pred: Array  # (15, 15) prior covariance at the end of the step (before the updates)
    dx: Array  # (15,) the correction injected after the updates (zero without a fix)
    blocks: UpdateBlocks | None  # with ``_step(..., with_blocks=True)``


def _output(state: FilterState, info: UpdateInfo, store: Store) -> FilterOutput:
    P = state.cov
    return FilterOutput(
        nav=state.nav,
        gyro_bias=state.gyro_bias,
        accel_bias=state.accel_bias,
        sigma=_safe_sqrt(jnp.diagonal(P)),
        sigma_rpy=rpy_sigma(state.nav.q_nb, P[ATT, ATT]),
        updates=info,
        cov=P if store == "full" else None,
    )


def _no_update() -> UpdateInfo:
    false = jnp.zeros(2, bool)
    return UpdateInfo(false, false, jnp.zeros(2), jnp.zeros(2, jnp.int32))


def _step(state: FilterState, s: StepData, with_blocks: bool = False):
    """One IMU step: propagate nominal state and covariance, update with a fix, reset.

    Returns:
        ``(new_state, info, aux)`` with :class:`StepAux` (its ``blocks`` None unless
        ``with_blocks``). A padding step (``s.valid`` False) returns the state unchanged (and
        an identity ``Phi``, no update).
    """
    p, nav = state.params, state.nav
    dt = jnp.where(s.valid, s.t - nav.t, 1.0)
    t_end = jnp.where(s.valid, s.t, nav.t + 1.0)
    a = p.gyro_matrix_inv @ (s.dtheta_b - state.gyro_bias * dt)
    u = p.accel_matrix_inv @ (s.dv_b - state.accel_bias * dt)
    a_prev = jnp.where(state.has_prev, state.dtheta_prev, a)
    u_prev = jnp.where(state.has_prev, state.dv_prev, u)
    # The mechanization's own coning/sculling on a 3-row window: its second step is this one.
    zero3 = jnp.zeros(3)
    window = Imu(
        jnp.stack([nav.t - dt, nav.t, t_end]),
        jnp.stack([zero3, a_prev, a]),
        jnp.stack([zero3, u_prev, u]),
    )
    inp = jax.tree.map(lambda x: x[1], step_inputs(window))
    pred = _step_forward(nav, inp)

    C_nb = dcm_from_quat(nav.q_nb)
    F = error_dynamics(nav, C_nb @ (u / dt), C_nb, p.noise)
    Phi, P_pred = propagate_covariance(state.cov, F, process_noise_density(C_nb, p.noise), dt)

    # Most steps carry no fix: ``cond`` skips the update there (under vmap it becomes a
    # select).
    def fix():
        C_pred = dcm_from_quat(pred.q_nb)
        P_post, dx, info, blocks = _gps_update(pred, nav.v_n, C_pred, a / dt, dt, P_pred, s, p)
        return P_post, dx, info, blocks if with_blocks else None

    def no_fix():
        blocks = _no_blocks() if with_blocks else None
        return P_pred, jnp.zeros(N_ERROR), _no_update(), blocks

    P_post, dx, info, blocks = jax.lax.cond(s.has_fix, fix, no_fix)
    nav_new, b_g, b_a = inject(pred, state.gyro_bias, state.accel_bias, dx)
    new = FilterState(nav_new, b_g, b_a, P_post, a, u, jnp.asarray(True), p)
    new = jax.tree.map(lambda x, y: jnp.where(s.valid, x, y), new, state)
    info = jax.tree.map(lambda x: jnp.where(s.valid, x, jnp.zeros_like(x)), info)
    if with_blocks:
        blocks = blocks._replace(accept=blocks.accept & s.valid)
    aux = StepAux(jnp.where(s.valid, Phi, jnp.eye(N_ERROR)), P_pred, dx, blocks)
    return new, info, aux


def _pack(leaves, batch_dims: int = 0) -> Array:
    flat = [jnp.reshape(x, x.shape[:batch_dims] + (-1,)).astype(jnp.float64) for x in leaves]
    return jnp.concatenate(flat, axis=-1)


def _unpack(rows: Array, like):
    leaves, tree = jax.tree.flatten(like)
    out, i = [], 0
    for x in leaves:
        n = math.prod(x.shape)
        out.append(rows[..., i : i + n].reshape(rows.shape[:-1] + x.shape).astype(x.dtype))
        i += n
    return jax.tree.unflatten(tree, out)


def packed_scan(body, carry, xs, reverse: bool = False):
    """``lax.scan(body, carry, xs)`` with the inputs and the outputs of each step packed into
    one float64 vector each (booleans and integers are exact in float64).

    XLA:CPU runs the kernels of a loop body concurrently once more than 8 of them are ready
    at a time (its ``ThunkExecutor``), handing work between threads, which for kernels this
    small costs far more than it saves; a slice and a write per field of a step are each such
    a kernel, all ready at once. Measured on 2 cores: filter steps up to 3x slower when that
    happens (visible in a ``jax.profiler`` trace as the step's kernels alternating threads).
    The same holds for a ``cond`` branch: the GPS update is a ``scan`` over its two blocks,
    since unrolling them made the whole step concurrent.
    """
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), xs)
    out_like = jax.eval_shape(body, carry, like)[1]

    def wrapped(c, row):
        c, out = body(c, _unpack(row, like))
        return c, _pack(jax.tree.leaves(out))

    carry, packed = jax.lax.scan(wrapped, carry, _pack(jax.tree.leaves(xs), 1), reverse=reverse)
    return carry, _unpack(packed, out_like)


def _chunk_scan(state: FilterState, steps: StepData, store: Store):
    """The filter over one chunk: ``(state, FilterOutput)``; the attitude sigmas are taken
    after the scan, vectorised over the chunk."""

    def body(st, s):
        new, info, _ = _step(st, s)
        P = new.cov
        out = (new.nav, new.gyro_bias, new.accel_bias, jnp.diagonal(P), P[ATT, ATT], info)
        return new, out + (P if store == "full" else None,)

    state, (nav, b_g, b_a, var, P_att, info, cov) = packed_scan(body, state, steps)
    sigma_rpy = jax.vmap(rpy_sigma)(nav.q_nb, P_att)
    return state, FilterOutput(nav, b_g, b_a, _safe_sqrt(var), sigma_rpy, info, cov)


# ----------------------------------------------------------------------------- GPS placement


def place_fixes(t_steps: Array, t_prev: Array, valid: Array, gps: GpsFixes):
    """Put each GPS fix on the IMU step whose interval ``(t[k-1], t[k]]`` contains it.

    Args:
        t_steps: (L,) end times of the steps, increasing over the valid prefix.
        t_prev: () start time of the first step.
        valid: (L,) bool, a prefix of True.
        gps: the fixes (M,).

    Returns:
        ``(fields, k)``: the fix fields of :class:`StepData` for the L steps, and (M,) the
        step of each fix (-1 where it falls outside).
    """
    L = t_steps.shape[0]
    m = gps.t.shape[0]
    t_search = jnp.where(valid, t_steps, jnp.inf)
    k = jnp.searchsorted(t_search, gps.t, side="left")
    k_safe = jnp.minimum(k, L - 1)
    ok = jnp.isfinite(gps.t) & (gps.t > t_prev) & (k < L) & valid[k_safe]
    idx = jnp.where(ok, k, L)  # L is out of bounds: dropped by the scatters

    def put(values, fill, shape):
        return jnp.full(shape, fill, values.dtype).at[idx].set(values, mode="drop")

    llh = jnp.stack([gps.lat_rad, gps.lon_rad, gps.h_m], axis=-1)
    fields = dict(
        has_fix=put(jnp.ones(m, bool), False, (L,)),
        fix_dt=put(t_steps[k_safe] - gps.t, 0.0, (L,)),
        fix_llh=put(llh, 0.0, (L, 3)),
        fix_v_n=put(jnp.asarray(gps.v_n, jnp.float64), 0.0, (L, 3)),
        fix_pos_sigma=put(sigma3(gps.pos_sigma_m, m), 1.0, (L, 3)),
        fix_vel_sigma=put(sigma3(gps.vel_sigma_m_s, m), 1.0, (L, 3)),
    )
    return fields, jnp.where(ok, k, -1).astype(jnp.int32)


def _chi2_ppf(p: float, dof: int) -> float:
    """The chi-square quantile of ``p`` for ``dof`` in 1..3 (the gate's measurement rows), in
    closed form and without SciPy (scipy.special cost ~0.05 s CPU of every process's start;
    scipy.stats a second): dof 2 is exact, ``-2 log(1 - p)``; dof 1 and 3 are Newton's
    method on the upper tail, ``erfc(sqrt(x/2))`` (+ ``sqrt(2x/pi) exp(-x/2)`` for 3), from
    dof 2's quantile, to the last bits (tests/test_filter.py: within 1e-13 of
    ``scipy.stats.chi2.ppf``)."""
    if dof == 2:
        return -2.0 * math.log1p(-p)
    if dof not in (1, 3):
        raise ValueError(f"dof must be 1, 2 or 3, got {dof!r}")
    q = 1.0 - p  # the upper tail (exact in float for p >= 0.5)
    x = -2.0 * math.log(q)  # dof 2's quantile: a start on the right side of both
    for _ in range(100):
        r = math.sqrt(x / 2.0)
        tail, pdf = math.erfc(r), math.exp(-x / 2.0) / math.sqrt(2.0 * math.pi * x)
        if dof == 3:
            tail += 2.0 * x * pdf
            pdf *= x
        step = (tail - q) / pdf  # d tail / dx = -pdf
        x_new = max(x + step, x / 10.0)
        if abs(x_new - x) <= 4e-16 * x:
            return x_new
        x = x_new
    return x


def _chi2_table(gate_probability: float | None) -> Array:
    if gate_probability is None:
        return jnp.full(4, jnp.inf)
    if not 0.0 < gate_probability < 1.0:
        raise ValueError(f"gate_probability must be in (0, 1), got {gate_probability!r}")
    return jnp.asarray([np.inf] + [_chi2_ppf(gate_probability, k) for k in (1, 2, 3)])
