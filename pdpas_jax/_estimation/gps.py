"""The GPS measurement: the one fixes type and the one antenna model, for the filter and the fits.

A receiver reports the position and velocity of its antenna. With the antenna at ``l_b`` in the
IMU body frame (FRD, ``[gps].lever_arm_m``)::

    r_ant = r + C_nb l_b
    v_ant_n = v_n + C_nb (omega_eb_b x l_b),   omega_eb_b = omega_ib_b - C_bn omega_ie_n

(Groves 2013, eqs. 14.121-14.122). The velocity a receiver measures is the antenna's with
respect to the Earth (its Doppler is taken against the Earth-fixed frame), so the rate that
swings the lever arm is the body's rate with respect to the Earth, ``omega_eb``: the gyros'
``omega_ib`` less the Earth rate. (Subtracting the transport rate too, ``omega_nb``, would
remove a rotation of the local-level axes that does not move the antenna relative to the
Earth: ``|omega_en| |l_b|``, about 1e-5 m/s at 60 m/s and a 1 m lever arm.)

Used by:

* the error-state filter (``step.py``): :func:`antenna_offset_n`, :func:`antenna_velocity_n`
  and their rows of the measurement matrix :func:`antenna_rows`, with the position innovation
  in local-level NED metres from geodetic coordinates (:func:`position_difference_n`);
* the fits (``calibration``): :func:`predict_antenna` along an INS trajectory (interpolated to
  each fix time) and :func:`tangent_fixes`, the fixes resolved in the drop's tangent plane and
  whitened-residual ready (padding and missing rows carry zero weight).

Fixes are :class:`GpsFixes`, built from a drop by :func:`pdpas_jax.fixes_from_drop` (one set
of default sigmas, documented there) or from arrays by :func:`pdpas_jax.fixes_from_ned`.
Padding: a fix whose ``t`` is not finite is ignored everywhere, so records of different
lengths share one compiled filter or fit.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from .._core.earth import earth_rate_n, geodetic_to_ned, ned_to_geodetic, radii
from .._core.rotation import dcm_from_quat, quat_normalize, skew
from .._core.state import Imu, NavState

# Where a receiver states no sigma (the rationale: pdpas_jax._data.fixes, module docstring).
DEFAULT_POS_SIGMA_M = 3.0  # m, per position axis
DEFAULT_VEL_SIGMA_M_S = 0.1  # m/s, per velocity axis


class GpsFixes(NamedTuple):
    """GPS (antenna) position and velocity fixes, M of them, in increasing time.

    A fix whose ``t`` is not finite is padding; a row (position or velocity) whose values or
    sigmas are not finite is left out (a fix without velocity has ``v_n = nan``).
    """

    t: Array  # (M,) s, on the IMU's time base; non-finite entries are ignored (padding)
    lat_rad: Array  # (M,) geodetic latitude of the antenna, rad
    lon_rad: Array  # (M,) longitude, rad
    h_m: Array  # (M,) ellipsoidal height, m
    v_n: Array  # (M, 3) antenna velocity, m/s, NED; nan rows: position-only fixes
    pos_sigma_m: Array  # (M,) or (M, 3) 1-sigma of [n, e, d] position, m
    vel_sigma_m_s: Array  # (M,) or (M, 3) 1-sigma of [vn, ve, vd], m/s

    @property
    def weight(self) -> Array:
        """(M,) 1.0 for a fix (finite time), 0.0 for padding."""
        return jnp.isfinite(jnp.asarray(self.t)).astype(jnp.float64)


def sigma3(sigma, m: int) -> Array:
    """A per-fix sigma of shape (M,) or (M, 3) (or a scalar) as (M, 3)."""
    x = jnp.asarray(sigma, jnp.float64)
    return jnp.broadcast_to(x[..., None] if x.ndim == 1 else x, (m, 3))


# ------------------------------------------------------------------------ the antenna model


def antenna_offset_n(C_nb: Array, lever_arm_b: Array) -> Array:
    """``C_nb l_b``: the antenna relative to the IMU, NED, m ((..., 3, 3), (3,) -> (..., 3))."""
    return jnp.einsum("...ij,j->...i", C_nb, lever_arm_b)


def body_rate_eb(C_nb: Array, omega_ib_b: Array, lat_rad: Array) -> Array:
    """``omega_eb_b = omega_ib_b - C_bn omega_ie_n``: body rate relative to the Earth, rad/s.

    Shapes: (..., 3, 3), (..., 3), (...) -> (..., 3).
    """
    return omega_ib_b - jnp.einsum("...ji,...j->...i", C_nb, earth_rate_n(lat_rad))


def antenna_velocity_n(v_n: Array, C_nb: Array, omega_eb_b: Array, lever_arm_b: Array) -> Array:
    """``v_n + C_nb (omega_eb_b x l_b)``: the antenna's velocity relative to the Earth, NED, m/s.

    Shapes: (..., 3), (..., 3, 3), (..., 3), (3,) -> (..., 3).
    """
    return v_n + jnp.einsum("...ij,...j->...i", C_nb, jnp.cross(omega_eb_b, lever_arm_b))


def antenna_rows(C_nb: Array, omega_ib_b: Array, lat_rad: Array, lever_arm_b: Array):
    """Rows of the measurement matrix of the antenna position and velocity, error-state order
    ``[dr_n, dv_n, psi_n, db_g, db_a]`` (truth minus nominal; ``C_nb = (I + [psi x]) C_hat``,
    ``omega_ib = omega_hat - db_g``).

    * position: ``d r_ant = dr + psi x l_n``, so ``[I, 0, -[l_n x], 0, 0]``;
    * velocity: ``v_ant = v + C (omega_ib x l) - omega_ie x (C l)``, so ``[0, I, -[(C (omega_ib
      x l)) x] + [omega_ie x][l_n x], C [l x], 0]`` (the latitude dependence of the Earth rate,
      1e-11 m/s per m of position error for a 1 m lever arm, is neglected).

    Args:
        C_nb: (3, 3) nominal attitude.  omega_ib_b: (3,) rad/s, corrected gyro rate.
        lat_rad: () nominal latitude.  lever_arm_b: (3,) m, antenna in body FRD.

    Returns:
        ``(H_p, H_v)``, each (3, 15).
    """
    eye, zero = jnp.eye(3), jnp.zeros((3, 3))
    l_n = C_nb @ lever_arm_b
    swing_n = C_nb @ jnp.cross(omega_ib_b, lever_arm_b)
    H_p = jnp.block([[eye, zero, -skew(l_n), zero, zero]])
    att_v = -skew(swing_n) + skew(earth_rate_n(lat_rad)) @ skew(l_n)
    H_v = jnp.block([[zero, eye, att_v, C_nb @ skew(lever_arm_b), zero]])
    return H_p, H_v


def position_difference_n(llh: Array, lat_rad: Array, lon_rad: Array, h_m: Array) -> Array:
    """``llh - (lat, lon, h)`` as local-level NED metres at the second point (first order):
    ``[(R_M + h) dlat, (R_N + h) cos(lat) dlon, -dh]``, longitude wrapped to (-pi, pi].

    Args:
        llh: (3,) ``[lat rad, lon rad, h m]`` of the fix.
        lat_rad, lon_rad, h_m: () the nominal position.
    """
    R_M, R_N = radii(lat_rad)
    dlon = jnp.remainder(llh[1] - lon_rad + jnp.pi, 2.0 * jnp.pi) - jnp.pi
    return jnp.stack(
        [(llh[0] - lat_rad) * (R_M + h_m), dlon * (R_N + h_m) * jnp.cos(lat_rad), -(llh[2] - h_m)]
    )


# ------------------------------------------------------------------------- fits: tangent plane


class TangentFixes(NamedTuple):
    """:class:`GpsFixes` resolved for a fit: tangent-plane positions, per-axis sigmas, weights.

    Every array is finite: padding and missing rows have zero weight (and unit sigma), so the
    whitened residuals and their derivatives are zero there.
    """

    t: Array  # (M,) s; padding gets the first fix's time (any time works at zero weight)
    r_t: Array  # (M, 3) m, antenna position, tangent-plane NED at the origin (0: none)
    v_n: Array  # (M, 3) m/s, antenna velocity, NED
    sigma_r: Array  # (M, 3) m, position standard deviation per axis
    sigma_v: Array  # (M, 3) m/s, velocity standard deviation per axis
    weight: Array  # (M,) 1 for a fix whose velocity is used, 0 for padding or a missing row
    weight_r: Array  # (M,) 1 for a fix whose position is used (0 without an origin)


def tangent_fixes(fixes: GpsFixes, origin: Array | None) -> TangentFixes:
    """The fixes as a fit uses them (pure, traceable; see :class:`TangentFixes`).

    Args:
        fixes: (M,) fixes, any padding (non-finite ``t``).
        origin: (3,) ``[lat0_rad, lon0_rad, h0_m]`` of the tangent plane, or ``None`` for a
            velocity-only fit (no position rows).
    """
    t = jnp.asarray(fixes.t, jnp.float64)
    m = t.shape[0]
    present = jnp.isfinite(t)
    sr, sv = sigma3(fixes.pos_sigma_m, m), sigma3(fixes.vel_sigma_m_s, m)
    v = jnp.asarray(fixes.v_n, jnp.float64)
    use_v = present & jnp.all(jnp.isfinite(v) & jnp.isfinite(sv) & (sv > 0), axis=-1)
    llh = jnp.stack([fixes.lat_rad, fixes.lon_rad, fixes.h_m], -1).astype(jnp.float64)
    if origin is None:
        use_r = jnp.zeros(m, bool)
        r_t = jnp.zeros((m, 3))
    else:
        use_r = present & jnp.all(jnp.isfinite(llh), -1)
        use_r = use_r & jnp.all(jnp.isfinite(sr) & (sr > 0), axis=-1)
        safe = jnp.where(use_r[:, None], llh, jnp.asarray(origin, jnp.float64))
        o = (origin[0], origin[1], origin[2])
        r_t = jnp.where(use_r[:, None], geodetic_to_ned(safe[:, 0], safe[:, 1], safe[:, 2], o), 0.0)
    t0 = jnp.where(present, t, jnp.inf).min() if m else 0.0
    return TangentFixes(
        jnp.where(present, t, jnp.where(jnp.isfinite(t0), t0, 0.0)),
        r_t,
        jnp.where(use_v[:, None], v, 0.0),
        jnp.where(use_r[:, None], sr, 1.0),
        jnp.where(use_v[:, None], sv, 1.0),
        use_v.astype(jnp.float64),
        use_r.astype(jnp.float64),
    )


def fixes_from_ned(
    t,
    r_t,
    v_n,
    sigma_r=DEFAULT_POS_SIGMA_M,
    sigma_v=DEFAULT_VEL_SIGMA_M_S,
    size=None,
    *,
    origin=None,
) -> GpsFixes:
    """Validated :class:`GpsFixes` from tangent-plane arrays (NumPy boundary), padded to
    ``size`` with ``t = nan``.

    Args:
        t: (K,) s, increasing.
        r_t: (K, 3) m, tangent-plane NED at ``origin``; ``None`` for velocity-only fixes (their
            positions are then ``nan``, left out by the filter and the fits).
        v_n: (K, 3) m/s, NED.
        sigma_r, sigma_v: scalars, (K,) or (K, 3) standard deviations (m, m/s), positive
            (default :data:`DEFAULT_POS_SIGMA_M`, :data:`DEFAULT_VEL_SIGMA_M_S`).
        size: pad to this many fixes (default K).
        origin: (3,) ``[lat0_rad, lon0_rad, h0_m]``; needed when ``r_t`` has rows.

    Raises:
        ValueError: on wrong shapes, non-finite values, non-increasing time, ``size < K``, or
            positions without an origin.
    """
    t = np.asarray(t, np.float64).reshape(-1)
    k = t.shape[0]
    v_n = np.asarray(v_n, np.float64)
    if r_t is not None and k and origin is None:
        raise ValueError("tangent-plane positions need the plane's origin")
    r = np.full((k, 3), np.nan) if r_t is None else np.asarray(r_t, np.float64)
    for name, x in (("v_n", v_n), ("r_t", r)):
        if x.shape != (k, 3):
            raise ValueError(f"GPS {name} must have shape ({k}, 3), got {x.shape}")
    sr, sv = _per_axis(sigma_r, k, "sigma_r"), _per_axis(sigma_v, k, "sigma_v")
    checked = [("t", t), ("v_n", v_n), ("sigma_r", sr), ("sigma_v", sv)]
    for name, x in checked + ([("r_t", r)] if r_t is not None else []):
        bad = np.flatnonzero(~np.isfinite(x.reshape(k, -1)).all(axis=1)) if k else []
        if len(bad):
            raise ValueError(f"GPS {name} is not finite at fix {int(bad[0])}")
    if np.any(sr <= 0) or np.any(sv <= 0):
        raise ValueError("GPS standard deviations must be positive")
    if k > 1 and np.any(np.diff(t) <= 0):
        raise ValueError(f"GPS t must increase (fix {int(np.argmin(np.diff(t) > 0)) + 1})")
    size = k if size is None else int(size)
    if size < k:
        raise ValueError(f"{k} fixes do not fit in size {size}")
    if r_t is None or not k:
        lat = lon = h = np.full(k, np.nan)
    else:
        o = tuple(float(x) for x in origin)
        lat, lon, h = (np.asarray(x) for x in ned_to_geodetic(jnp.asarray(r), o))
    return pad_fixes(GpsFixes(t, lat, lon, h, v_n, sr, sv), size)


def _per_axis(sigma, k: int, name: str) -> np.ndarray:
    s = np.asarray(sigma, np.float64)
    if s.ndim == 1 and s.shape[0] == k and k != 3:
        s = s[:, None]
    try:
        return np.array(np.broadcast_to(s, (k, 3)))
    except ValueError:
        msg = f"GPS {name} must be a scalar, ({k},) or ({k}, 3), got {s.shape}"
        raise ValueError(msg) from None


def pad_fixes(fixes: GpsFixes, size: int) -> GpsFixes:
    """Pad (M,) fixes to ``size`` rows with ``nan`` (padding), as float64 JAX arrays."""
    m = np.asarray(fixes.t).shape[0]
    if size < m:
        raise ValueError(f"{m} fixes do not fit in size {size}")

    def padded(x):
        x = np.asarray(x, np.float64)
        # device_put, not jnp.asarray (a ``stage`` program per shape, compiled per process)
        return jax.device_put(np.concatenate([x, np.full((size - m, *x.shape[1:]), np.nan)]))

    return GpsFixes(*(padded(x) for x in fixes))


# ------------------------------------------------------------------------ fits: prediction


class _Bracket(NamedTuple):
    k: Array  # (M,) int, index of the sample at or before the fix
    w: Array  # (M,) weight of sample k + 1 (linear interpolation)


def _bracket(t_samples: Array, t_fix: Array) -> _Bracket:
    n = t_samples.shape[0]
    k = jnp.clip(jnp.searchsorted(t_samples, t_fix, side="right") - 1, 0, n - 2)
    t0, t1 = t_samples[k], t_samples[k + 1]
    w = jnp.clip((t_fix - t0) / (t1 - t0), 0.0, 1.0)
    return _Bracket(k, w)


def _lerp(x: Array, b: _Bracket) -> Array:
    w = b.w.reshape(b.w.shape + (1,) * (x.ndim - 1))
    return (1.0 - w) * x[b.k] + w * x[b.k + 1]


class AntennaPrediction(NamedTuple):
    """The INS's prediction of the antenna at each fix."""

    r_t: Array  # (M, 3) m, tangent-plane NED (zero for a velocity-only prediction)
    v_n: Array  # (M, 3) m/s, NED
    C_nb: Array  # (M, 3, 3) attitude at the fix
    omega_eb_b: Array  # (M, 3) rad/s, body rate relative to the Earth at the fix


def predict_antenna(
    traj: NavState, imu: Imu, t_fix: Array, lever_arm_b: Array, origin: Array | None
) -> AntennaPrediction:
    """Antenna position and velocity predicted from an INS trajectory (pure, traceable).

    The INS state is interpolated linearly to the fix time (a quaternion interpolated
    linearly and renormalised, exact to ``(omega dt)^2 / 8`` at 200 Hz); ``omega_ib_b`` is the
    interval's mean rate from the increments. ``C_nb l_b`` is resolved in the local level
    frame and added to the tangent-plane position, whose axes differ by the distance from the
    origin over the Earth's radius (1.6e-4 rad at 1 km, 0.08 mm for a 0.5 m lever arm).

    Args:
        traj: the INS trajectory at the IMU samples (leading axis N).
        imu: the corrected increments the trajectory was integrated from (for the body rate).
        t_fix: (M,) fix times, s, within ``[imu.t[0], imu.t[-1]]`` (clamped otherwise).
        lever_arm_b: (3,) m, antenna position in the IMU body frame (FRD).
        origin: (3,) ``[lat0_rad, lon0_rad, h0_m]`` of the tangent plane, or ``None`` for a
            velocity-only prediction (``r_t`` is then zero).

    Returns:
        ``AntennaPrediction`` at the fixes.
    """
    b = _bracket(traj.t, t_fix)
    C_nb = dcm_from_quat(quat_normalize(_lerp(traj.q_nb, b)))
    v_n = _lerp(traj.v_n, b)
    lat, lon, h = _lerp(traj.lat_rad, b), _lerp(traj.lon_rad, b), _lerp(traj.h_m, b)
    dt = imu.t[b.k + 1] - imu.t[b.k]
    omega_eb_b = body_rate_eb(C_nb, imu.dtheta_b[b.k + 1] / dt[:, None], lat)
    if origin is None:
        r_ant = jnp.zeros_like(v_n)
    else:
        r_t = geodetic_to_ned(lat, lon, h, (origin[0], origin[1], origin[2]))
        r_ant = r_t + antenna_offset_n(C_nb, lever_arm_b)
    v_ant = antenna_velocity_n(v_n, C_nb, omega_eb_b, lever_arm_b)
    return AntennaPrediction(r_ant, v_ant, C_nb, omega_eb_b)


def velocity_residuals(pred: AntennaPrediction, fixes: TangentFixes) -> Array:
    """Whitened velocity residuals ``(GPS - INS) / sigma_v``, zero where unused: (M, 3)."""
    return fixes.weight[:, None] * (fixes.v_n - pred.v_n) / fixes.sigma_v


def position_residuals(pred: AntennaPrediction, fixes: TangentFixes, bias=0.0) -> Array:
    """Whitened position residuals ``(GPS - INS - bias) / sigma_r``, zero where unused: (M, 3)."""
    return fixes.weight_r[:, None] * (fixes.r_t - pred.r_t - bias) / fixes.sigma_r
