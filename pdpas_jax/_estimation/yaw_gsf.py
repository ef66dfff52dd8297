"""Heading from any start: a Gaussian-sum bank of small GPS-velocity filters over yaw hypotheses.

Without a heading source (no aircraft bus, a vertical take-off, a hover) the main EKF cannot be
started: its yaw is unknown by up to 180 deg, far outside what a linearised filter recovers from.
Yaw becomes observable once the vehicle accelerates horizontally: the IMU's specific force,
rotated into NED by the attitude, must match the acceleration the GPS velocity shows, and only
the right heading makes them agree.

The bank (after the idea of PX4's EKF-GSF yaw estimator, P. Riseborough, PX4/ecl
``EKFGSF_yaw``; this is an independent implementation with a different state) runs ``M`` small
error-state Kalman filters side by side, started at yaws ``yaw0 + 2 pi i / M``. Each one carries

* a full attitude quaternion ``q_nb`` propagated by the gyro increments (minus a gyro-bias
  estimate), initialised level (roll/pitch from the mean specific force of the first
  ``level_s``, corrected by the GPS acceleration over that span, so a start in accelerated
  flight levels too),
* the horizontal velocity ``v_ne`` (m/s, NED north/east), propagated from the specific-force
  increments rotated into NED (gravity has no horizontal component; Coriolis and transport
  rate, below 1e-3 m/s^2 at these speeds, are left out, as is the Earth rate, 15 deg/h),
* an 8-element error state ``[dv_n, dv_e, phi_n, phi_e, phi_d, dbg_x, dbg_y, dbg_z]``: velocity
  error (m/s), attitude error (rad, NED, ``C_true = (I + [phi x]) C_est``, so ``phi_d`` is the
  yaw error) and gyro-bias error (rad/s, body), with
  ``d(dv)/dt = -[f_n x] phi`` (horizontal rows) and ``d(phi)/dt = -C_nb dbg``,

updated at every GPS fix by its NED north/east velocity. After each update the error is folded
into ``q_nb``, ``v_ne`` and the bias, and each filter's weight is multiplied by the likelihood of
its innovation, ``N(r; 0, S)`` (log domain, renormalised, floored at ``weight_floor`` so that a
filter that later becomes right can win again). As in PX4's estimator, a filter whose innovation
is far outside its covariance (normalised innovation squared above ``nis_limit``) applies only a
scaled-down correction, so that a wrong hypothesis is not thrown around by its own linearisation;
its weight still takes the full likelihood.

The heading estimate is the Gaussian-sum (mixture) moment with wrapping: mean
``atan2(sum w sin(yaw_i), sum w cos(yaw_i))``, variance
``sum w (P_i[phi_d] + wrap(yaw_i - mean)^2)``.

IMU gaps (logger dropouts): an interval longer than ``gap_s`` is propagated with the increments
as given (by the package convention they cover the interval; a raw log's first sample after a
dropout covers only its own integration time) and its covariance is grown for the unknown motion
over the gap: yaw by ``(gap_yaw_rate * dt)^2``, tilt by ``(gap_tilt_rate * dt)^2``, velocity by
``(gap_accel * dt)^2``. GPS fixes continue across the gap.

Everything after the host-side placement of the fixes on IMU samples is one jitted
``lax.scan`` over time with ``jax.vmap`` over the hypotheses.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._core.compile import run_program
from .._core.errors import DropError
from .._core.rotation import (
    dcm_from_quat,
    quat_from_rotvec,
    quat_from_rpy,
    quat_multiply,
    quat_rotate,
    rotvec_from_quat,
    rpy_from_quat,
)
from .._core.state import Imu

__all__ = [
    "GsfNoise",
    "GsfResult",
    "YawVerdict",
    "level_rp",
    "place_fixes",
    "yaw_converged",
    "yaw_gsf",
]

G0 = 9.80665  # m/s^2, only to scale tilt from a specific force (its magnitude cancels)
NX = 8  # error state: dv_n, dv_e, phi_n, phi_e, phi_d, dbg_x, dbg_y, dbg_z


class GsfNoise(NamedTuple):
    """Noise settings of every filter in the bank (SI; defaults for a consumer MEMS IMU on a
    vibrating vehicle, deliberately loose: the bank must not be overconfident in any
    hypothesis).

    The velocity term covers accelerometer noise and vibration (PX4 multicopters show several
    m/s^2 per sample), bias and lever-arm effects, all unmodelled here; the attitude term covers
    gyro noise and coning; the bias terms are those of a consumer gyro (turn-on ~1 deg/s).
    """

    vel_rw_m_s_rt_s: float = 0.5  # m/s/sqrt(s): horizontal velocity process noise
    att_rw_rad_rt_s: float = 2e-3  # rad/sqrt(s): attitude process noise (~7 deg/sqrt(h))
    gyro_bias_sigma_rad_s: float = 0.02  # rad/s: initial gyro-bias sigma (~1.1 deg/s)
    gyro_bias_rw_rad_s_rt_s: float = 1e-4  # rad/s/sqrt(s): bias random walk
    tilt_sigma_rad: float = 0.05  # rad: initial roll/pitch sigma (~3 deg)
    vel_sigma_floor_m_s: float = 0.1  # m/s: floor on the GPS velocity sigma
    gap_yaw_rate_rad_s: float = 0.3  # rad/s: unknown yaw rate over an IMU gap
    gap_tilt_rate_rad_s: float = 0.05  # rad/s: unknown tilt rate over an IMU gap
    gap_accel_m_s2: float = 1.0  # m/s^2: unknown horizontal acceleration over an IMU gap
    nis_limit: float = 25.0  # NIS above which a filter's correction is scaled down
    weight_floor: float = 1e-6  # lower bound of a normalised weight


class GsfResult(NamedTuple):
    """Per-IMU-sample output of :func:`yaw_gsf` (leading axis: the N IMU samples; M models),
    host (NumPy) arrays."""

    t: Array  # (N,) s
    yaw: Array  # (N,) rad in (-pi, pi]: Gaussian-sum mean heading
    yaw_var: Array  # (N,) rad^2: Gaussian-sum variance (spread of the models included)
    roll_pitch: Array  # (N, 2) rad: weighted mean roll, pitch
    roll_pitch_var: Array  # (N, 2) rad^2: their Gaussian-sum variances (body-axis, first order)
    weights: Array  # (N, M): normalised model weights
    yaw_models: Array  # (N, M) rad: each model's yaw
    v_ne: Array  # (N, 2) m/s: weighted mean horizontal velocity, NED
    gyro_bias_b: Array  # (N, 3) rad/s: weighted mean gyro-bias estimate, body
    gps_used: Array  # (N,) bool: a GPS velocity fix was applied at this sample
    gap: Array  # (N,) bool: the interval ending here was longer than gap_s


class YawVerdict(NamedTuple):
    """Result of :func:`yaw_converged`."""

    converged: Array  # () bool
    index: Array  # () int: first sample at which the criterion has held for hold_s (-1: never)
    t: Array  # () s: its time (NaN: never)


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def place_fixes(imu_t, gps_t, gps_v_n, gps_sigma, max_offset_s: float = 0.02):
    """Put GPS velocity fixes on the nearest IMU samples (host-side, NumPy).

    A fix more than ``max_offset_s`` from every IMU sample (inside a dropout, or outside the
    record) is not used; of several fixes on one sample the last is kept.

    Args:
        imu_t: (N,) IMU sample times, s, increasing.
        gps_t: (K,) fix times, s (same clock).
        gps_v_n: (K, 2) or (K, 3) NED velocity, m/s (only north/east are used).
        gps_sigma: (K,), (K, 2) or (K, 3) velocity 1-sigma, m/s.
        max_offset_s: largest fix-to-sample distance, s.

    Returns:
        ``(valid, z, sigma)``: (N,) bool, (N, 2) m/s, (N, 2) m/s (zeros where not valid).
    """
    imu_t = np.asarray(imu_t, np.float64)
    gps_t = np.asarray(gps_t, np.float64).reshape(-1)
    v = np.asarray(gps_v_n, np.float64)
    k = gps_t.size
    if v.ndim != 2 or v.shape[0] != k or v.shape[1] not in (2, 3):
        raise ValueError(f"gps_v_n must be (K, 2) or (K, 3) with K = {k}, got {v.shape}")
    s = np.asarray(gps_sigma, np.float64)
    if s.ndim == 0:
        s = np.full((k, 2), float(s))
    elif s.ndim == 1 and s.size == k:
        s = np.repeat(s[:, None], 2, axis=1)
    elif s.ndim == 2 and s.shape[0] == k and s.shape[1] in (2, 3):
        s = s[:, :2]
    else:
        raise ValueError(f"gps_sigma must be (), (K,), (K, 2) or (K, 3), K = {k}; got {s.shape}")
    good = np.isfinite(gps_t) & np.all(np.isfinite(v[:, :2]), axis=1) & np.all(s > 0, axis=1)
    n = imu_t.size
    j = np.clip(np.searchsorted(imu_t, gps_t), 1, n - 1)
    j = np.where(np.abs(imu_t[j - 1] - gps_t) <= np.abs(imu_t[j] - gps_t), j - 1, j)
    good &= np.abs(imu_t[j] - gps_t) <= max_offset_s
    valid = np.zeros(n, bool)
    z = np.zeros((n, 2))
    sig = np.zeros((n, 2))
    order = np.argsort(gps_t, kind="stable")
    for i in order[good[order]]:  # ascending time: the last fix on a sample wins
        valid[j[i]] = True
        z[j[i]] = v[i, :2]
        sig[j[i]] = s[i]
    return valid, z, sig


def level_rp(f_b, a_n, yaw):
    """Roll and pitch that rotate a specific force into ``a_n - g`` at a given yaw.

    With ``a_n = 0`` this is plain levelling, ``roll = atan2(-f_y, -f_z)``,
    ``pitch = atan2(f_x, hypot(f_y, f_z))``; with a known NED acceleration (from GPS) the
    horizontal part of the specific force is accounted for, which needs the yaw.

    Args:
        f_b: (3,) mean specific force, m/s^2, body FRD.
        a_n: (3,) mean acceleration, m/s^2, NED.
        yaw: () rad.

    Returns:
        (2,) roll, pitch, rad (the solution nearest upright).
    """
    f_n = a_n - jnp.array([0.0, 0.0, G0])
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    # the target in the yawed frame: w = Rz(yaw)^T f_n, scaled to |f_b|
    w = jnp.array([c * f_n[0] + s * f_n[1], -s * f_n[0] + c * f_n[1], f_n[2]])
    w = w * jnp.linalg.norm(f_b) / jnp.linalg.norm(w)
    u = f_b
    # Ry(p) Rx(r) u = w. y-row: u_y cos r - u_z sin r = w_y.
    amp = jnp.hypot(u[1], u[2])
    alpha = jnp.arctan2(u[2], u[1])
    acos = jnp.arccos(jnp.clip(w[1] / amp, -1.0, 1.0))
    cands = jnp.stack([acos - alpha, -acos - alpha])
    # upright (small roll) choice: rotated z-component negative like w's
    vz = jnp.sin(cands) * u[1] + jnp.cos(cands) * u[2]
    vx = jnp.broadcast_to(u[0], vz.shape)
    score = jnp.abs(_wrap(cands)) + jnp.where(jnp.sign(vz) == jnp.sign(w[2]), 0.0, 10.0)
    k = jnp.argmin(score)
    r, v_x, v_z = _wrap(cands[k]), vx[k], vz[k]
    p = _wrap(jnp.arctan2(v_z, v_x) - jnp.arctan2(w[2], w[0]))
    return jnp.stack([r, p])


class _Model(NamedTuple):
    q_nb: Array  # (4,)
    v_ne: Array  # (2,)
    bg_b: Array  # (3,)
    P: Array  # (8, 8)
    log_w: Array  # ()


class _Step(NamedTuple):
    dtheta_b: Array
    dv_b: Array
    dt: Array
    gap: Array
    has_fix: Array
    z: Array
    r_var: Array


def _predict(m: _Model, s: _Step, noise: GsfNoise) -> _Model:
    dth = s.dtheta_b - m.bg_b * s.dt
    C = dcm_from_quat(m.q_nb)
    dv_n = C @ s.dv_b  # dv_b is resolved in the body frame at the start of the step
    v = m.v_ne + dv_n[:2]
    q = quat_multiply(m.q_nb, quat_from_rotvec(dth))
    q = q / jnp.linalg.norm(q)
    F = jnp.eye(NX)
    # horizontal rows of -[dv_n x]: d(dv_n) = dv_d phi_e - dv_e phi_d ... (signs below)
    F = F.at[0, 3].set(dv_n[2]).at[0, 4].set(-dv_n[1])
    F = F.at[1, 2].set(-dv_n[2]).at[1, 4].set(dv_n[0])
    F = F.at[2:5, 5:8].set(-C * s.dt)
    dt = s.dt
    gapv = jnp.where(s.gap, (noise.gap_accel_m_s2 * dt) ** 2, 0.0)
    gapt = jnp.where(s.gap, (noise.gap_tilt_rate_rad_s * dt) ** 2, 0.0)
    gapy = jnp.where(s.gap, (noise.gap_yaw_rate_rad_s * dt) ** 2, 0.0)
    qv = noise.vel_rw_m_s_rt_s**2 * dt + gapv
    qa = noise.att_rw_rad_rt_s**2 * dt
    qb = noise.gyro_bias_rw_rad_s_rt_s**2 * dt
    Q = jnp.diag(jnp.stack([qv, qv, qa + gapt, qa + gapt, qa + gapy, qb, qb, qb]))
    P = F @ m.P @ F.T + Q
    return m._replace(q_nb=q, v_ne=v, P=0.5 * (P + P.T))


def _update(m: _Model, s: _Step, noise: GsfNoise) -> _Model:
    H = jnp.zeros((2, NX)).at[0, 0].set(1.0).at[1, 1].set(1.0)
    R = jnp.diag(s.r_var)
    r = s.z - m.v_ne
    S = m.P[:2, :2] + R
    det_S = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    S_inv = jnp.array([[S[1, 1], -S[0, 1]], [-S[1, 0], S[0, 0]]]) / det_S
    nis = r @ S_inv @ r
    K = m.P[:, :2] @ S_inv
    scale = jnp.minimum(1.0, jnp.sqrt(noise.nis_limit / jnp.maximum(nis, 1e-30)))
    dx = K @ (r * scale)
    IKH = jnp.eye(NX) - K @ H
    P = IKH @ m.P @ IKH.T + K @ R @ K.T
    q = quat_multiply(quat_from_rotvec(dx[2:5]), m.q_nb)
    log_like = -0.5 * (nis + jnp.log(det_S) + 2.0 * jnp.log(2.0 * jnp.pi))
    new = _Model(
        q_nb=q / jnp.linalg.norm(q),
        v_ne=m.v_ne + dx[:2],
        bg_b=m.bg_b + dx[5:8],
        P=0.5 * (P + P.T),
        log_w=m.log_w + log_like,
    )
    return jax.tree.map(lambda a, b: jnp.where(s.has_fix, a, b), new, m)


def _normalise(log_w, floor):
    log_w = log_w - jax.scipy.special.logsumexp(log_w)
    log_w = jnp.maximum(log_w, jnp.log(floor))
    return log_w - jax.scipy.special.logsumexp(log_w)


def _mixture(models: _Model):
    w = jnp.exp(models.log_w)
    rpy = rpy_from_quat(models.q_nb)  # (M, 3)
    yaw_i = rpy[:, 2]
    yaw = jnp.arctan2(w @ jnp.sin(yaw_i), w @ jnp.cos(yaw_i))
    dyaw = _wrap(yaw_i - yaw)
    yaw_var = w @ (models.P[:, 4, 4] + dyaw**2)
    # tilt errors in NED -> body roll/pitch errors: [d_roll, d_pitch] ~ Rz(yaw)^T [phi_n, phi_e]
    c, s = jnp.cos(yaw_i), jnp.sin(yaw_i)
    Pt = models.P[:, 2:4, 2:4]
    var_roll = c * c * Pt[:, 0, 0] + 2 * c * s * Pt[:, 0, 1] + s * s * Pt[:, 1, 1]
    var_pitch = s * s * Pt[:, 0, 0] - 2 * c * s * Pt[:, 0, 1] + c * c * Pt[:, 1, 1]
    rp_i = rpy[:, :2]
    rp = w @ rp_i
    rp_var = w @ (jnp.stack([var_roll, var_pitch], axis=1) + (rp_i - rp) ** 2)
    return yaw, yaw_var, rp, rp_var, w, yaw_i, w @ models.v_ne, w @ models.bg_b


CHUNK = 2048  # IMU steps per compiled scan call: one compilation serves every record length


def _bank_step(models: _Model, s: _Step, noise: GsfNoise):
    models = jax.vmap(_predict, in_axes=(0, None, None))(models, s, noise)
    models = jax.vmap(_update, in_axes=(0, None, None))(models, s, noise)
    models = models._replace(log_w=_normalise(models.log_w, noise.weight_floor))
    return models, _mixture(models)


@jax.jit
def _run_chunk(models: _Model, steps: _Step, noise: GsfNoise):
    # models: leading (S, M) axes (S independent banks, e.g. several grid offsets)
    def step(ms, s):
        return jax.vmap(_bank_step, in_axes=(0, None, None))(ms, s, noise)

    return jax.lax.scan(step, models, steps)


def _run_bank(steps: _Step, init: _Model, noise: GsfNoise):
    """Scan ``steps`` (N,) in chunks of CHUNK (the last padded with do-nothing steps)."""
    n = steps.dt.shape[0]
    n_pad = -n % CHUNK
    pad = _Step(
        dtheta_b=np.zeros((n_pad, 3)), dv_b=np.zeros((n_pad, 3)), dt=np.zeros(n_pad),
        gap=np.zeros(n_pad, bool), has_fix=np.zeros(n_pad, bool), z=np.zeros((n_pad, 2)),
        r_var=np.ones((n_pad, 2)),
    )
    full = jax.tree.map(lambda x, y: np.concatenate([np.asarray(x), y]), steps, pad)
    models, outs = init, []
    for k in range(0, n + n_pad, CHUNK):
        chunk = jax.tree.map(lambda x, k=k: x[k : k + CHUNK], full)
        models, out = run_program("yaw_gsf_chunk", _run_chunk, models, chunk, noise)
        outs.append(out)
    # outputs: time first, then S
    return [np.concatenate([np.asarray(o[i]) for o in outs])[:n] for i in range(len(outs[0]))]


@jax.jit
def _compose(q_acc, dv_acc, dth, dv):
    # one sample into a block: dv (with the half-step rotation of the sample) resolved in the
    # block's start frame, then the rotation appended
    dv_acc = dv_acc + quat_rotate(q_acc, dv + 0.5 * jnp.cross(dth, dv))
    q_acc = quat_multiply(q_acc, quat_from_rotvec(dth))
    return q_acc / jnp.linalg.norm(q_acc, axis=-1, keepdims=True), dv_acc


def _blocks(t, dth, dv, gap, k: int):
    """Sum samples 1.. into blocks of k: (B+1,) times (row 0 = t[0]), increments, dt, gap.

    Rotations are composed exactly and each velocity increment is resolved in the block's
    start frame, so a block is one exact step for the bank (up to the per-sample half-step
    rotation of ``dv``).
    """
    n1 = t.size - 1
    nb = -(-n1 // k)
    pad = nb * k - n1
    dth_p = np.concatenate([dth[1:], np.zeros((pad, 3))]).reshape(nb, k, 3)
    dv_p = np.concatenate([dv[1:], np.zeros((pad, 3))]).reshape(nb, k, 3)
    # host arrays in, compiled programs (run_program: stored executables under ``pdpas``) for
    # the arithmetic: an eager JAX operation costs a new process a lowering each
    q = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (nb, 1))
    acc = np.zeros((nb, 3))
    for i in range(k):
        q, acc = run_program("yaw_gsf_compose", _compose, q, acc, dth_p[:, i], dv_p[:, i])
    rotvec = np.asarray(run_program("yaw_gsf_rotvec", _rotvec_from_quat, q))
    dth_b = np.concatenate([np.zeros((1, 3)), rotvec])
    dv_b = np.concatenate([np.zeros((1, 3)), np.asarray(acc)])
    last = np.minimum(np.arange(1, nb + 1) * k, n1)  # index (into t) of each block's end
    tb = np.concatenate([t[:1], t[last]])
    gap_b = np.concatenate([[False], np.add.reduceat(gap[1:], np.arange(0, n1, k)) > 0])
    return tb, dth_b, dv_b, np.diff(tb, prepend=tb[0]), gap_b


_level_all = jax.jit(jax.vmap(level_rp, in_axes=(None, None, 0)))
_quat_from_rpy = jax.jit(quat_from_rpy)
_rotvec_from_quat = jax.jit(rotvec_from_quat)


def _gps_acceleration(gps_t, gps_v, t0, t1):
    """Least-squares slope of the GPS velocity over [t0, t1] (at least 3 fixes), else 0."""
    sel = (gps_t >= t0) & (gps_t <= t1) & np.all(np.isfinite(gps_v), axis=1)
    if sel.sum() < 3:
        return np.zeros(3)
    tt = gps_t[sel] - gps_t[sel].mean()
    return (tt @ (gps_v[sel] - gps_v[sel].mean(axis=0))) / (tt @ tt)


def yaw_gsf(
    imu: Imu,
    gps_t,
    gps_v_n,
    gps_vel_sigma,
    *,
    n_models: int = 12,
    yaw0_rad: float = 0.0,
    level_s: float = 1.0,
    roll_pitch0_rad=None,
    gyro_bias_b=None,
    gyro_bias_sigma_rad_s: float | None = None,
    gap_s: float | None = None,
    rate_hz: float | None = 50.0,
    noise: GsfNoise | None = None,
) -> GsfResult:
    """Run the yaw Gaussian-sum filter bank over one record (see the module docstring).

    Args:
        imu: :class:`~pdpas_jax.Imu` increments (N samples, float64; row 0's increments ignored).
        gps_t: (K,) GPS fix times, s, the IMU's clock.
        gps_v_n: (K, 2) or (K, 3) GPS velocity, NED, m/s (north/east used).
        gps_vel_sigma: (K,), (K, 2) or (K, 3) velocity 1-sigma, m/s (floored at
            ``noise.vel_sigma_floor_m_s``).
        n_models: M, the number of yaw hypotheses (one compilation per value).
        yaw0_rad: yaw of hypothesis 0, rad; the others are spaced ``2 pi / M`` from it. The
            result should not depend on it. An (S,) array runs S independent banks (one per
            start) in the same vmapped scan, and every output gains a leading S axis.
        level_s: span from the first sample over which the specific force (and the GPS
            acceleration) is averaged to level, s.
        roll_pitch0_rad: (2,) initial roll, pitch, rad, instead of levelling.
        gyro_bias_b: (3,) initial gyro-bias estimate, rad/s, body (e.g. from a motionless span);
            default zero.
        gyro_bias_sigma_rad_s: its 1-sigma; default ``noise.gyro_bias_sigma_rad_s``.
        gap_s: intervals longer than this are IMU gaps (default 5 median intervals).
        rate_hz: rate of the bank's steps, Hz: the IMU samples are combined into blocks of
            ``round(imu_rate / rate_hz)`` (exact rotation composition); None: every sample.
            GPS fixes are placed on the nearest block end.
        noise: :class:`GsfNoise`; default consumer-MEMS settings.

    Returns:
        :class:`GsfResult`, one row per step (block end times; row 0 is ``imu.t[0]``).

    Raises:
        DropError: non-float64 or malformed IMU, non-increasing times, no usable GPS fix.
    """
    noise = GsfNoise() if noise is None else noise
    t = np.asarray(imu.t)
    dth = np.asarray(imu.dtheta_b)
    dv = np.asarray(imu.dv_b)
    if t.dtype != np.float64 or dth.dtype != np.float64 or dv.dtype != np.float64:
        raise DropError("yaw_gsf needs float64 IMU arrays (enable jax_enable_x64)", file="imu.csv")
    n = t.size
    if n < 3 or dth.shape != (n, 3) or dv.shape != (n, 3):
        raise DropError(f"IMU arrays must be (N,), (N, 3), (N, 3) with N >= 3; got {t.shape}, "
                        f"{dth.shape}, {dv.shape}", file="imu.csv")
    dt = np.diff(t, prepend=t[0])
    bad = np.flatnonzero(dt[1:] <= 0)
    if bad.size:
        raise DropError("IMU times must increase", file="imu.csv", column="t", row=int(bad[0]) + 1)
    dt_nom = float(np.median(dt[1:]))
    gap_s = 5.0 * dt_nom if gap_s is None else float(gap_s)
    k_block = max(1, round(1.0 / (rate_hz * dt_nom))) if rate_hz else 1
    tb, dth_b, dv_b, dt_b, gap_b = _blocks(t, dth, dv, dt > gap_s, k_block)
    gps_t = np.asarray(gps_t, np.float64).reshape(-1)
    gps_v = np.asarray(gps_v_n, np.float64)
    valid, z, sig = place_fixes(tb, gps_t, gps_v, gps_vel_sigma, 0.5 * k_block * dt_nom + 1e-3)
    if not valid.any():
        raise DropError("no GPS velocity fix falls inside the IMU record", file="gps.csv")
    sig = np.maximum(sig, noise.vel_sigma_floor_m_s)

    starts = np.atleast_1d(np.asarray(yaw0_rad, np.float64))
    n_s = starts.size
    m = n_models
    yaws = (starts[:, None] + 2.0 * np.pi * np.arange(m) / m).reshape(-1)  # (S*M,)
    k_lev = min(max(2, int(np.searchsorted(t, t[0] + level_s))), n)
    f_b = dv[1:k_lev].sum(axis=0) / (t[k_lev - 1] - t[0])
    if roll_pitch0_rad is None:
        gv = gps_v if gps_v.shape[1] == 3 else np.column_stack([gps_v, np.zeros(len(gps_v))])
        a_n = _gps_acceleration(gps_t, gv, t[0] - 0.5 * level_s, t[k_lev - 1] + 0.5 * level_s)
        rp = np.asarray(run_program("yaw_gsf_level", _level_all, f_b, a_n, np.asarray(yaws)))
    else:
        rp = np.broadcast_to(np.asarray(roll_pitch0_rad, np.float64), (yaws.size, 2))
    q0 = np.asarray(run_program("quat_from_rpy", _quat_from_rpy, np.column_stack([rp, yaws])))
    j0 = int(np.argmax(valid))
    bg0 = np.zeros(3) if gyro_bias_b is None else np.asarray(gyro_bias_b, np.float64)
    sb = noise.gyro_bias_sigma_rad_s if gyro_bias_sigma_rad_s is None else gyro_bias_sigma_rad_s
    yaw_sigma0 = np.pi / m  # half the spacing: neighbouring hypotheses overlap at 1 sigma
    sv = max(float(sig[j0].max()), 0.5)  # the first fix may be far from t[0]
    P0 = np.diag([sv**2, sv**2, noise.tilt_sigma_rad**2, noise.tilt_sigma_rad**2,
                  yaw_sigma0**2, sb**2, sb**2, sb**2])
    init = _Model(
        q_nb=q0.reshape(n_s, m, 4),
        v_ne=np.ascontiguousarray(np.broadcast_to(z[j0], (n_s, m, 2))),
        bg_b=np.ascontiguousarray(np.broadcast_to(bg0, (n_s, m, 3))),
        P=np.ascontiguousarray(np.broadcast_to(P0, (n_s, m, NX, NX))),
        log_w=np.full((n_s, m), -math.log(m)),
    )
    steps = _Step(
        dtheta_b=dth_b, dv_b=dv_b, dt=dt_b, gap=gap_b, has_fix=valid, z=z,
        r_var=np.where(valid[:, None], sig**2, 1.0),
    )
    noise = GsfNoise(*(np.asarray(x, np.float64) for x in noise))
    out = _run_bank(steps, init, noise)
    if np.ndim(yaw0_rad) == 0:
        out = [o[:, 0] for o in out]
    else:
        out = [np.moveaxis(o, 1, 0) for o in out]  # starts first
    yaw, yaw_var, rp_o, rp_var, w, yaw_i, v_ne, bg = out  # host arrays (NumPy)
    return GsfResult(
        t=np.asarray(tb),
        yaw=yaw,
        yaw_var=yaw_var,
        roll_pitch=rp_o,
        roll_pitch_var=rp_var,
        weights=w,
        yaw_models=yaw_i,
        v_ne=v_ne,
        gyro_bias_b=bg,
        gps_used=np.asarray(valid),
        gap=np.asarray(gap_b),
    )


@jax.jit
def yaw_converged(t, yaw_var, sigma_max_rad=0.05, hold_s=5.0) -> YawVerdict:
    """Whether (and when) the heading is known: yaw sigma below a threshold for a while.

    Args:
        t: (N,) s, increasing.
        yaw_var: (N,) rad^2 (``GsfResult.yaw_var``).
        sigma_max_rad: threshold on ``sqrt(yaw_var)``, rad (default 0.05, 2.9 deg).
        hold_s: how long the sigma must stay below it without a break, s.

    Returns:
        :class:`YawVerdict`: the first sample at which the sigma has been below the threshold for
        ``hold_s`` (the time from which a filter can be started with this heading).
    """
    t = jnp.asarray(t)
    ok = jnp.sqrt(jnp.asarray(yaw_var)) < sigma_max_rad
    k = jnp.arange(t.shape[0])
    last_bad = jax.lax.cummax(jnp.where(ok, -1, k))
    start = jnp.clip(last_bad + 1, 0, t.shape[0] - 1)
    held = ok & (t - t[start] >= hold_s)
    found = jnp.any(held)
    idx = jnp.where(found, jnp.argmax(held), -1)
    t_found = jnp.where(found, t[jnp.maximum(idx, 0)], jnp.nan)
    return YawVerdict(converged=found, index=idx, t=t_found)
