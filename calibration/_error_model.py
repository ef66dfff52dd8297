"""The INS error model as a Gauss-Newton curvature model for the joint fit.

The joint fit has ~100 parameters (bias-spline coefficients); a forward-mode Jacobian through the
strapdown costs one tangent pass per parameter. Its curvature is instead taken from the linear
INS error equations (the psi-angle model; Groves 2013, section 14.2; Titterton and Weston 2004,
chapter 12), evaluated along the current trajectory::

    eps(t)   = E0 d(rpy0) - int C_nb (d b_g + diag(omega_b) d s_g + dM_g omega_b) dt   attitude
    dv(t)    = d v0 + int (eps x f_n - C_nb (d b_a + diag(f_b) d s_a)) dt     velocity error
    dp(t)    = A d(anchor) + int dv dt                                        position error
    d v_ant  = dv + C_nb [omega_eb_b x] d l_b - (C_nb (omega_eb_b x l_b)) x eps
               + C_nb [l_b x] (d b_g + diag(omega_b) d s_g)     (the lever arm's rate term)
    d r_ant  = dp + C_nb d l_b - (C_nb l_b) x eps

with ``C_hat = (I + [eps x]) C`` and the biases removed as ``omega = (I + S)^-1 (omega_m - b)``.
The Coriolis, gravity and transport-rate feedback terms are left out: over a drop (minutes)
they change the sensitivities by ``2 Omega T``, ``(g / R) T^2`` (a few per cent at most). The
model is integrated on chunks of ``chunk`` IMU samples (exact sums of ``C_nb dt``,
``C_nb diag(dtheta)``, ``C_nb dv`` within a chunk; the spline basis at the chunk centre, where it
varies by ``chunk dt / spacing`` of a knot interval), so its cost is independent of the IMU rate
and tiny next to the mechanization. The residual it linearises is always the exact one; the
model's 1-3 % error shifts the fit's fixed point by a few hundredths of a sigma (the exact
gradient polish of ``_joint`` measures it) and slows the last iterations. A test compares it
with the exact ``jacfwd`` Jacobian block by block.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

import pdpas_jax as pj

from ._spline import dense, spline_basis

# Misalignment entries (row i, column j), the order of ``_joint.OFF_DIAGONAL``.
_MIS_ROWS = np.array([0, 0, 1, 1, 2, 2])
_MIS_COLS = np.array([1, 2, 0, 2, 0, 1])


class Columns(NamedTuple):
    """Where each parameter block sits in the parameter vector (static ints; None: not fitted)."""

    rpy: int
    v_n: int
    anchor: int | None
    lever_arm: int | None
    position_bias: int | None
    gyro_coef: int
    accel_coef: int
    gyro_scale: int | None
    accel_scale: int | None
    gyro_misalign: int | None
    accel_misalign: int | None
    n_coef: int
    size: int


def rpy_to_eps(rpy: Array) -> Array:
    """(3, 3) ``d eps_n / d rpy``: the NED small rotation of a change of Euler angles."""

    def eps(d):
        C = pj.dcm_from_rpy(rpy + d) @ pj.dcm_from_rpy(rpy).T
        return pj.rotvec_from_dcm(C)

    return jax.jacfwd(eps)(jnp.zeros(3, rpy.dtype))


def _place(block: Array, col: int | None, size: int) -> Array:
    """Put a (..., 3, b) block of columns at ``col`` in a (..., 3, size) array of zeros."""
    out = jnp.zeros(block.shape[:-1] + (size,), block.dtype)
    if col is None:
        return out
    return out.at[..., col : col + block.shape[-1]].set(block)


def model_jacobian(
    traj: pj.NavState,
    imu_c: pj.Imu,
    pred: pj.AntennaPrediction,
    fixes: pj.TangentFixes,
    rpy0: Array,
    lever_arm_b: Array,
    anchor_A: Array,
    knot_t0: Array,
    knot_spacing: Array,
    cols: Columns,
    chunk: int,
    use_position: bool,
) -> Array:
    """Curvature-model Jacobian of the whitened data residuals, rows ``[v (3M); r (3M)]``.

    Args:
        traj: the trajectory at the linearisation point (N samples).
        imu_c: the corrected increments it was integrated from.
        pred: the antenna prediction at the fixes.
        fixes: the fixes (weights and sigmas whiten the rows).
        rpy0: (3,) rad, the initial Euler angles.
        lever_arm_b: (3,) m.
        anchor_A: (3, 3) NED displacement of the initial position per anchor parameter.
        knot_t0, knot_spacing: () s, the spline's knots.
        cols: parameter layout.
        chunk: IMU steps per chunk (static).
        use_position: include the position rows (static).

    Returns:
        (3M or 6M, P) Jacobian of ``(GPS - INS) / sigma``.
    """
    P = cols.size
    K = cols.n_coef
    C = pj.dcm_from_quat(traj.q_nb)
    C_step = 0.5 * (C[:-1] + C[1:])  # (N-1, 3, 3) over each step
    dt = jnp.diff(imu_c.t)
    dth = imu_c.dtheta_b[1:]
    dv = imu_c.dv_b[1:]
    n_steps = dt.shape[0]
    n_chunks = -(-n_steps // chunk)
    pad = n_chunks * chunk - n_steps

    def chunks(x):
        x = jnp.concatenate([x, jnp.zeros((pad, *x.shape[1:]), x.dtype)])
        return x.reshape(n_chunks, chunk, *x.shape[1:]).sum(1)

    SC = chunks(C_step * dt[:, None, None])  # sum C dt
    SG = chunks(C_step * dth[:, None, :])  # sum C diag(dtheta)
    SA = chunks(C_step * dv[:, None, :])  # sum C diag(dv)
    F = chunks(jnp.einsum("kij,kj->ki", C_step, dv))  # sum f_n dt
    T = chunks(dt)
    t_end = jnp.concatenate([imu_c.t[1:], jnp.full(pad, imu_c.t[-1])])
    t_bound = jnp.concatenate([imu_c.t[:1], t_end.reshape(n_chunks, chunk)[:, -1]])
    t_mid = 0.5 * (t_bound[:-1] + t_bound[1:])
    B = dense(spline_basis(t_mid, knot_t0, knot_spacing, K), K)  # (Nc, K)

    def spline_cols(S):  # (Nc, 3, 3) -> (Nc, 3, 3K), column i * 3 + a = -S[:, :, a] B_i
        return -(S[:, :, None, :] * B[:, None, :, None]).reshape(n_chunks, 3, 3 * K)

    d_eps = _place(spline_cols(SC), cols.gyro_coef, P)
    if cols.gyro_scale is not None:
        d_eps = d_eps + _place(-SG, cols.gyro_scale, P)
    d_va = _place(spline_cols(SC), cols.accel_coef, P)
    if cols.accel_scale is not None:
        d_va = d_va + _place(-SA, cols.accel_scale, P)
    if cols.gyro_misalign is not None:
        # M[i, j] reads true axis j into sensor axis i: the rate error -M w moves column i of
        # C_nb by the increment on axis j (the scale factor is the i == j case).
        def off(x):  # (n, 3) increments -> (Nc, 3, 6) sums of C[:, i] x_j
            full = chunks(C_step[:, :, :, None] * x[:, None, None, :])  # (Nc, 3, 3, 3)
            return full[:, :, _MIS_ROWS, _MIS_COLS]

        d_eps = d_eps + _place(-off(dth), cols.gyro_misalign, P)
        d_va = d_va + _place(-off(dv), cols.accel_misalign, P)

    eps0 = _place(rpy_to_eps(rpy0), cols.rpy, P)
    eps = eps0 + jnp.concatenate([jnp.zeros((1, 3, P)), jnp.cumsum(d_eps, 0)])  # (Nc+1, 3, P)
    eps_mid = eps[:-1] + 0.5 * d_eps
    d_vel = -jnp.einsum("kij,kjp->kip", jax.vmap(pj.skew)(F), eps_mid) + d_va
    v0 = _place(jnp.eye(3), cols.v_n, P)
    dvel = v0 + jnp.concatenate([jnp.zeros((1, 3, P)), jnp.cumsum(d_vel, 0)])
    p0 = _place(anchor_A, cols.anchor, P)
    d_pos = 0.5 * (dvel[:-1] + dvel[1:]) * T[:, None, None]
    dpos = p0 + jnp.concatenate([jnp.zeros((1, 3, P)), jnp.cumsum(d_pos, 0)])

    k = jnp.clip(jnp.searchsorted(t_bound, fixes.t, side="right") - 1, 0, n_chunks - 1)
    w = jnp.clip((fixes.t - t_bound[k]) / (t_bound[k + 1] - t_bound[k]), 0.0, 1.0)[:, None, None]

    def at_fixes(x):
        return (1.0 - w) * x[k] + w * x[k + 1]

    eps_m = at_fixes(eps)
    lever_v_n = jnp.einsum("mij,mj->mi", pred.C_nb, jnp.cross(pred.omega_eb_b, lever_arm_b))
    dv_ant = at_fixes(dvel) - jnp.einsum("mij,mjp->mip", jax.vmap(pj.skew)(lever_v_n), eps_m)
    if cols.lever_arm is not None:
        omega_x = jax.vmap(pj.skew)(pred.omega_eb_b)
        dv_ant = dv_ant + _place(jnp.einsum("mij,mjk->mik", pred.C_nb, omega_x), cols.lever_arm, P)
    # The gyro errors also change the body rate in the lever arm's velocity term.
    C_lx = jnp.einsum("mij,jk->mik", pred.C_nb, pj.skew(lever_arm_b))
    B_fix = dense(spline_basis(fixes.t, knot_t0, knot_spacing, K), K)  # (M, K)
    m = fixes.t.shape[0]
    lever_gyro = (C_lx[:, :, None, :] * B_fix[:, None, :, None]).reshape(m, 3, 3 * K)
    dv_ant = dv_ant + _place(lever_gyro, cols.gyro_coef, P)
    if cols.gyro_scale is not None:
        dv_ant = dv_ant + _place(C_lx * pred.omega_eb_b[:, None, :], cols.gyro_scale, P)
    if cols.gyro_misalign is not None:
        lever_mis = C_lx[:, :, _MIS_ROWS] * pred.omega_eb_b[:, None, _MIS_COLS]
        dv_ant = dv_ant + _place(lever_mis, cols.gyro_misalign, P)
    rows = [-(fixes.weight[:, None] / fixes.sigma_v)[..., None] * dv_ant]
    if use_position:
        lever_n = jnp.einsum("mij,j->mi", pred.C_nb, lever_arm_b)
        dr_ant = at_fixes(dpos) - jnp.einsum("mij,mjp->mip", jax.vmap(pj.skew)(lever_n), eps_m)
        if cols.lever_arm is not None:
            dr_ant = dr_ant + _place(pred.C_nb, cols.lever_arm, P)
        if cols.position_bias is not None:
            dr_ant = dr_ant + _place(
                jnp.broadcast_to(jnp.eye(3), pred.C_nb.shape), cols.position_bias, P
            )
        rows.append(-(fixes.weight_r[:, None] / fixes.sigma_r)[..., None] * dr_ant)
    return jnp.concatenate([r.reshape(-1, P) for r in rows])
