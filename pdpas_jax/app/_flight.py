"""Records that are not drops (``kind = "flight"``): start, noise, biases and logger dropouts.

A flight has no aircraft phase: every GPS row is the vehicle's own, no drop event is looked
for, and the solution runs from the first IMU sample (or ``[time] first_motion``). What the
drop chain takes from the aircraft (the 1553 heading, the stationary span stated in
``drop.toml``, a datasheet) a flight must find in its own record:

* **Heading** (:func:`heading_start`): the yaw Gaussian-sum bank
  (:func:`pdpas_jax._estimation.alignment.coarse_align`, after PX4's EKF-GSF) finds the heading
  in flight and the time from which it is known. The main filter is then started *at the
  record's start*, not at that time: the bank's attitude at the time the heading is known is
  carried back to the first sample by the gyro increments (the bank's gyro bias removed; the
  Earth rate, under 15 deg/h, neglected), and the yaw sigma there is the bank's, grown for the
  bias drift over the carry and floored at :data:`YAW_SIGMA_FLOOR_DEG`. Why this and not a
  filter started at the heading time with a smoother run backward from it: once the bank has
  picked its hypothesis the remaining yaw error is a few degrees, inside the EKF's linear range,
  so one forward filter and one RTS smoother over the whole record use every GPS fix (those
  before the heading time too, which a late start would drop) and carry the heading back to
  the start by the smoother's ordinary backward pass, with no reverse mechanization to write.
* **Noise** (:func:`flight_noise`): ``[imu]`` priors when the log states them; else the Allan
  deviation of a motionless span (:func:`pdpas_jax._estimation.noise_id.estimate_noise`), never
  below the documented consumer-MEMS default term by term (a span on the ground shows the
  bench noise; flight vibration only adds to it), else that default.
* **Process noise** (:func:`process_noise_scale`): the bench Allan figures, scaled up where
  the record's own GPS, withheld in 10 s and 20 s windows inside uninterrupted fixes, shows
  the smoother's covariance across an outage too small (vibration, bias drift, the
  receiver's slow wander: what a 5 Hz filter's one-step innovations cannot see).
* **Biases** (:func:`flight_biases`): the mean rate of a motionless span at the start (the
  Earth rate removed with the attitude found above), else zero with the turn-on prior.
* **Dropouts** (:func:`run_best_flight`): the data layer bridges IMU gaps of up to 10 s
  (:mod:`pdpas_jax._data.gaps`). One filter and one smoother run across every bridged span,
  with the bridge's measured error for the gap added as process noise over it (attitude and
  velocity random walks; the position follows: :func:`gap_process_noise`), so the smoother
  carries the fixes on both sides across the span, weighed by that error.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._core.compile import run_program
from .._core.earth import radii
from .._core.errors import DropError
from .._core.imu import SensorErrors
from .._core.rotation import dcm_from_quat, quat_from_rpy, rpy_from_quat
from .._core.state import Imu, NavState
from .._data.drop import Drop
from .._data.gaps import ImuGap
from .._estimation.alignment import coarse_align
from .._estimation.error_dynamics import ATT, VEL
from .._estimation.gps import DEFAULT_POS_SIGMA_M, DEFAULT_VEL_SIGMA_M_S, sigma3
from .._estimation.noise_id import CONSUMER_MEMS_DEFAULT, estimate_noise, find_motionless
from .._estimation.yaw_gsf import GsfNoise

DEG = math.pi / 180.0
G0 = 9.80665
OMEGA_IE = 7.292115e-5  # rad/s, WGS84 Earth rate
ALIGN_YAW_SIGMA_DEG = 12.0  # the heading counts as known below this (EKF's linear range)
ALIGN_HOLD_S = 5.0
YAW_SIGMA_FLOOR_DEG = 5.0  # the main filter's yaw sigma at the start is never below this
CARRY_GYRO_BIAS_SIGMA = 0.05 * DEG  # rad/s: the bank's residual gyro bias over the carry back

# Rotations of host arrays as compiled programs (run through `run_program`: stored executables
# under ``pdpas``): an eager JAX call costs a new process a lowering of each of its operations.
_quat_from_rpy = jax.jit(quat_from_rpy)
_rpy_from_quat = jax.jit(rpy_from_quat)
_dcm_from_quat = jax.jit(dcm_from_quat)


class HeadingStart(NamedTuple):
    """The attitude the main filter starts from (see :func:`heading_start`)."""

    t: float  # s: the filter's start (the record's first sample)
    rpy_rad: np.ndarray  # (3,) roll, pitch, yaw at t
    sigma_rpy_rad: np.ndarray  # (3,) their 1-sigma
    source: str
    t_known: float | None  # s: when the bank held the heading (None: fallback)
    converged: bool
    gyro_bias_b: np.ndarray  # (3,) rad/s: the bank's gyro-bias estimate


# ----------------------------------------------------------------------------- quaternions


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product, scalar first, broadcast over leading axes (numpy)."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def _qexp(rotvec: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * a
    k = np.where(a > 1e-12, np.sin(half) / np.where(a > 1e-12, a, 1.0), 0.5)
    return np.concatenate([np.cos(half), k * rotvec], axis=-1)


def body_rotation(dtheta_b: np.ndarray, bias_dt_b: np.ndarray) -> np.ndarray:
    """``q_{b0 bk}``: the body's rotation over the increments (rows 1..k), biases removed, as one
    quaternion (ordered product by pairwise reduction; Earth rate not removed)."""
    q = _qexp(np.asarray(dtheta_b[1:], np.float64) - bias_dt_b)
    if q.shape[0] == 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    while q.shape[0] > 1:
        if q.shape[0] % 2:
            q = np.concatenate([q, [[1.0, 0.0, 0.0, 0.0]]])
        q = _qmul(q[0::2], q[1::2])
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q[0]


# ------------------------------------------------------------------------------- heading


def _gps_velocity(drop: Drop):
    g = drop.gps
    v = g[["vn", "ve", "vd"]].to_numpy(np.float64)
    if "vel_sigma_m_s" in g:
        sig = g["vel_sigma_m_s"].to_numpy(np.float64)
    else:
        sig = np.full(len(g), DEFAULT_VEL_SIGMA_M_S)
    return g["t"].to_numpy(np.float64), v, sig


def bank_noise(drop: Drop) -> GsfNoise | None:
    """The yaw bank's noise: its consumer default (None), with the gyro-bias prior the drop
    states (``[imu] gyro_turn_on_bias_deg_h``, e.g. NaveGo's ``gb_sta``) where it states one.
    Why: the bank's z-gyro bias is observable only while the vehicle turns or accelerates; a
    prior far tighter than the sensor's turn-on bias keeps the estimate short of it over the
    straight legs between, the heading drifts and the bank ends overconfident (NaveGo imu1,
    3 deg/s against the default 1.15: eight starts 7.7 deg apart). A motionless span's bias,
    where there is one, still takes precedence (:func:`coarse_align`)."""
    v = ((drop.settings.raw or {}).get("imu") or {}).get("gyro_turn_on_bias_deg_h")
    if isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) > 0:
        return GsfNoise(gyro_bias_sigma_rad_s=abs(float(v)) * DEG / 3600.0)
    return None


def heading_start(drop: Drop, imu: Imu, yaw0_rad: float = 0.0) -> HeadingStart:
    """Roll, pitch and yaw at the record's start, the heading found in flight.

    Args:
        drop: a flight (its GPS velocities and their sigmas are used).
        imu: (N,) increments from the filter's start.
        yaw0_rad: yaw of the bank's first hypothesis (the result should not depend on it).

    Returns:
        :class:`HeadingStart` at ``imu.t[0]`` (see the module docstring). When the bank
        cannot run (no GPS velocity inside the record) the fallback is roll and pitch levelled
        on the first second and the GPS-track yaw with a 30 deg sigma, and ``source`` says so.
    """
    t = np.asarray(imu.t, np.float64)
    gt, gv, gs = _gps_velocity(drop)
    try:
        a = coarse_align(
            imu,
            gt,
            gv,
            gs,
            yaw_sigma_max_rad=ALIGN_YAW_SIGMA_DEG * DEG,
            hold_s=ALIGN_HOLD_S,
            yaw0_rad=yaw0_rad,
            noise=bank_noise(drop),
        )
    except DropError as e:
        return _fallback_heading(drop, imu, f"yaw bank could not run ({e})")
    k = int(a.index)
    dt = np.diff(t[: k + 1], prepend=t[0])[1:, None]
    q_b0_bk = body_rotation(np.asarray(imu.dtheta_b)[: k + 1], np.asarray(a.gyro_bias_b) * dt)
    q_nbk = np.asarray(run_program("quat_from_rpy", _quat_from_rpy, np.asarray(a.rpy_rad)))
    conj = q_b0_bk * np.array([1.0, -1.0, -1.0, -1.0])
    q_nb0 = _qmul(q_nbk, conj)
    rpy0 = np.asarray(run_program("rpy_from_quat", _rpy_from_quat, q_nb0))
    carry = CARRY_GYRO_BIAS_SIGMA * (t[k] - t[0])
    sig = np.hypot(np.asarray(a.rpy_sigma_rad), carry)
    sig[:2] = np.maximum(sig[:2], 1.0 * DEG)
    sig[2] = max(sig[2], YAW_SIGMA_FLOOR_DEG * DEG)
    how = "held" if a.converged else "NOT held (smallest sigma used)"
    source = (
        f"yaw Gaussian-sum bank: heading sigma below {ALIGN_YAW_SIGMA_DEG:g} deg {how} for "
        f"{ALIGN_HOLD_S:g} s from t={a.t:.2f} s (yaw {math.degrees(a.rpy_rad[2]):.1f} +- "
        f"{math.degrees(a.rpy_sigma_rad[2]):.1f} deg), carried back {t[k] - t[0]:.1f} s to the "
        "record's start by the gyros; position and velocity from GPS"
    )
    return HeadingStart(
        float(t[0]), rpy0, sig, source, float(a.t), bool(a.converged), np.asarray(a.gyro_bias_b)
    )


def _fallback_heading(drop: Drop, imu: Imu, why: str) -> HeadingStart:
    t = np.asarray(imu.t)
    k = max(int(np.searchsorted(t, t[0] + 1.0)), 2)
    f = np.asarray(imu.dv_b)[1:k].sum(axis=0)
    roll, pitch = math.atan2(-f[1], -f[2]), math.atan2(f[0], math.hypot(f[1], f[2]))
    g = drop.gps
    vn, ve = (float(np.interp(t[0], g["t"], g[c])) for c in ("vn", "ve"))
    rpy = np.array([roll, pitch, math.atan2(ve, vn)])
    return HeadingStart(
        float(t[0]),
        rpy,
        np.array([2.0, 2.0, 30.0]) * DEG,
        f"fallback: levelling + GPS-track yaw ({why})",
        None,
        False,
        np.zeros(3),
    )


# ------------------------------------------------------------------------- noise, biases


def flight_noise(drop: Drop, imu: Imu) -> tuple[Drop, dict]:
    """The flight's noise model (see the module docstring): the drop with its ``[imu]`` noise
    settings filled where the log stated none, and the summary's ``noise_model`` block."""
    s = drop.settings
    keys = (
        "gyro_arw_deg_rt_h",
        "gyro_bias_instability_deg_h",
        "accel_vrw_m_s_rt_h",
        "accel_bias_instability_mg",
    )
    stated = {k: getattr(s, k) for k in keys}
    if all(v is not None for v in stated.values()):
        return drop, {"source": "drop.toml [imu] priors", "values": stated}
    try:
        est = estimate_noise(imu)
    except ValueError as e:  # a span the Allan fit cannot use (e.g. noise-free, synthetic)
        est = CONSUMER_MEMS_DEFAULT._replace(note=f"Allan fit failed ({e}): default used")
    default = CONSUMER_MEMS_DEFAULT.as_imu_settings()
    values, per_term = {}, {}
    for k in keys:
        if stated[k] is not None:
            values[k], per_term[k] = float(stated[k]), "drop.toml"
            continue
        from_span = est.as_imu_settings()[k]
        term_src = est.white_source if ("arw" in k or "vrw" in k) else est.bias_source
        if term_src.startswith("allan") and from_span > default[k]:
            values[k], per_term[k] = from_span, f"{term_src} (motionless span)"
        else:
            values[k], per_term[k] = (
                default[k],
                "consumer-MEMS default"
                + (" (the span's estimate was lower)" if term_src.startswith("allan") else ""),
            )
    info = {
        "source": (
            "Allan deviation of the motionless span, floored at the consumer-MEMS default"
            if est.span is not None and est.source != "default"
            else "consumer-MEMS default (no usable motionless span)"
        ),
        "values": values,
        "per_term": per_term,
        "span_s": est.span_s,
        "allan_estimate": est.as_imu_settings() if est.source != "default" else None,
        "note": est.note,
    }
    new = dataclasses.replace(drop, settings=dataclasses.replace(s, **values))
    return new, info


def flight_biases(
    imu: Imu,
    start: HeadingStart,
    lat_rad: float,
    noise_settings: dict,
    turn_on: tuple[float, float] | None = None,
) -> tuple[SensorErrors, tuple, dict]:
    """Constant gyro bias from a motionless span at the record's start (Earth rate removed with
    the start attitude), else zero; both triads with their 1-sigma (turn-on priors: ``turn_on``,
    ``(gyro rad/s, accel m/s^2)``, where the drop states them, see
    :func:`_sensor_model.turn_on_priors`; else ten times the bias instability, floored)."""
    g_instab = noise_settings["gyro_bias_instability_deg_h"] * DEG / 3600.0
    a_instab = noise_settings["accel_bias_instability_mg"] * G0 * 1e-3
    if turn_on is None:
        turn_on_g = max(10.0 * g_instab, 30.0 * DEG / 3600.0)
        turn_on_a = max(10.0 * a_instab, 3e-3 * G0)
    else:
        turn_on_g, turn_on_a = turn_on
    t = np.asarray(imu.t)
    span = find_motionless(imu)
    sig_a = np.full(3, turn_on_a)
    if span is None or t[span[0]] - t[0] > 1.0:
        return (
            SensorErrors.zeros(),
            (np.full(3, turn_on_g), sig_a),
            {"source": "none (no motionless span at the start): biases from the flight fit"},
        )
    a, b = span
    T = float(t[b - 1] - t[a])
    mean = np.asarray(imu.dtheta_b)[a + 1 : b].sum(axis=0) / T
    C_nb = _dcm(start.rpy_rad)
    w_ie_n = OMEGA_IE * np.array([math.cos(lat_rad), 0.0, -math.sin(lat_rad)])
    bias = mean - C_nb.T @ w_ie_n
    arw = noise_settings["gyro_arw_deg_rt_h"] * DEG / 60.0
    sig_g = np.full(3, math.hypot(arw / math.sqrt(T), g_instab, 5.0 * DEG / 3600.0))
    errors = SensorErrors.zeros()._replace(gyro_bias=jnp.asarray(bias))
    info = {
        "source": f"motionless span {t[a]:.2f}..{t[b - 1]:.2f} s (found in the record)",
        "heading_source": "the yaw bank (Earth rate removed with it)",
        "gyro_bias_deg_h": {
            "value": (bias / DEG * 3600).tolist(),
            "sigma": (sig_g / DEG * 3600).tolist(),
        },
    }
    return errors, (sig_g, sig_a), info


def _dcm(rpy) -> np.ndarray:
    from .._core.rotation import dcm_from_rpy

    return np.asarray(dcm_from_rpy(jnp.asarray(rpy)))


def flight_initial_state(drop: Drop, start: HeadingStart):
    """Position and velocity from the GPS at the start (the receiver's own sigmas, doubled),
    the attitude of :func:`heading_start`: ``(NavState, sigma dict)``."""
    g = drop.gps
    t0 = start.t
    lat, lon, h, vn, ve, vd = (
        float(np.interp(t0, g["t"], g[c])) for c in ("lat_deg", "lon_deg", "h_m", "vn", "ve", "vd")
    )
    k = int(np.clip(np.searchsorted(g["t"].to_numpy(), t0), 0, len(g) - 1))
    ps = float(g["pos_sigma_m"].iloc[k]) if "pos_sigma_m" in g else DEFAULT_POS_SIGMA_M
    pd_ = float(g["pos_sigma_d_m"].iloc[k]) if "pos_sigma_d_m" in g else ps
    vs = float(g["vel_sigma_m_s"].iloc[k]) if "vel_sigma_m_s" in g else DEFAULT_VEL_SIGMA_M_S
    state = NavState(
        jnp.float64(t0),
        quat_from_rpy(jnp.asarray(start.rpy_rad)),
        jnp.asarray([vn, ve, vd], jnp.float64),
        jnp.float64(math.radians(lat)),
        jnp.float64(math.radians(lon)),
        jnp.float64(h),
    )
    sigma = {
        "pos_m": [2 * ps, 2 * ps, 2 * pd_],
        "vel_m_s": [2 * vs] * 3,
        "att_rad": np.asarray(start.sigma_rpy_rad).tolist(),
    }
    return state, sigma


# ------------------------------------------------------------------- bridged IMU gaps


def gap_growth(gap: ImuGap) -> dict:
    """1-sigma growth of the filter's errors over a bridged span, from the bridge's measured
    error (:class:`ImuGap`): attitude (tilt from the two horizontal body axes, yaw from the
    vertical one; the vehicle near level), velocity (the velocity increment's error and the
    tilt's, ``g * tilt * T / 2``) and position (``T / 2`` of the velocity's)."""
    T = gap.length_s
    th = np.asarray(gap.sigma_angle_rad)
    tilt = math.hypot(th[0], th[1])
    att = np.array([tilt, tilt, th[2]])
    dv = float(np.max(gap.sigma_dv_m_s))
    vel = np.full(3, math.hypot(dv, G0 * tilt * T / 2.0))
    return {"att_rad": att, "vel_m_s": vel, "pos_m": vel * T / 2.0}


def gap_mask(drop: Drop, imu_t: np.ndarray) -> np.ndarray:
    """The ``gap`` column of the bridged IMU table on the given sample times (False without
    one)."""
    if "gap" not in drop.imu:
        return np.zeros(len(imu_t), bool)
    t = drop.imu["t"].to_numpy(np.float64)
    idx = np.clip(np.searchsorted(t, np.asarray(imu_t) - 1e-9), 0, len(t) - 1)
    return drop.imu["gap"].to_numpy(bool)[idx]


def gap_process_noise(imu_t: np.ndarray, gaps: list[ImuGap], n_error: int) -> np.ndarray | None:
    """The filter's extra process variance over the bridged spans (``mr_filter``'s
    ``process_extra``): ``(N - 1, n_error)``, zero outside the spans, None without one.

    Over a bridged span the bridge's measured error (:class:`ImuGap`) enters as a random walk
    spread evenly in time: attitude (tilt from the two horizontal body axes, yaw from the
    vertical one, the vehicle near level) and velocity (the velocity increment's error). The
    tilt's effect on the velocity, and both on the position, follow from the error dynamics
    over the span; :func:`gap_growth` gives their end-of-span size for the summary. Why one
    filter and smoother across the span rather than a restart after it: the state after a
    gap is the state before it plus the bridge's error, so the smoother carries the fixes on
    each side across it, weighed by that error (a restart throws away the correlation, the
    sensor-error states and, for the smoother, every fix on the other side)."""
    t = np.asarray(imu_t, np.float64)
    out = np.zeros((t.size - 1, n_error))
    used = False
    for g in gaps:
        if g.small or g.length_s <= 0:
            continue
        in_span = (t[1:] > g.t_start) & (t[1:] <= g.t_end + 1e-9)
        if not in_span.any():
            continue
        used = True
        w = np.diff(t)[in_span] / g.length_s
        grow = gap_growth(g)
        dv = float(np.max(g.sigma_dv_m_s))
        out[in_span, ATT] += np.asarray(grow["att_rad"]) ** 2 * w[:, None]
        out[in_span, VEL] += dv**2 * w[:, None]
    return out if used else None


# ------------------------------------------------------- process noise from the record


# Withheld-fix check of the process noise (:func:`process_noise_scale`): GPS withheld in
# windows of these lengths in turn, CV_SPACING_S of fixes kept between them.
CV_WINDOWS_S = (10.0, 20.0)
CV_SPACING_S = 15.0
CV_MARGIN_S = 5.0  # s of uninterrupted fixes either side of a window
CV_MAX_FIX_GAP_S = 1.0  # s: a longer interval between fixes is an outage
CV_MAX_SCALE = 1.0e4  # variance: at most 100x the densities
CV_ITERATIONS = 4  # bisections after the bracket
CV_BRACKET = 8.0  # factor between the bracketing trials
CV_TOLERANCE = 0.1  # |log| of the normalised error ratio accepted as 1
CHI2_1_MEDIAN = 0.454936423119572  # median of chi-square with one degree of freedom


def cv_mask(t_fix: np.ndarray) -> np.ndarray:
    """(M,) the fixes :func:`process_noise_scale` withholds: windows of
    :data:`CV_WINDOWS_S` in turn, each inside uninterrupted fixes (no interval over
    :data:`CV_MAX_FIX_GAP_S`) from :data:`CV_MARGIN_S` before it to as long after it, and
    :data:`CV_SPACING_S` after it before the next. A window that would hold or adjoin an
    outage already in the record is moved on: the check measures outages of its own length
    in ordinary flight (a logger's dropout takes the GPS and the IMU together, and the error
    across it is the bridge's, weighed by its own process noise). All False where none fits."""
    t = np.asarray(t_fix, np.float64)
    fin = np.isfinite(t)
    out = np.zeros(t.size, bool)
    tf = np.sort(t[fin])
    if tf.size < 2:
        return out
    gap_at = tf[:-1][np.diff(tf) > CV_MAX_FIX_GAP_S]  # fix before each interruption
    gap_to = tf[1:][np.diff(tf) > CV_MAX_FIX_GAP_S]

    def clean(lo: float, hi: float) -> bool:  # fixes throughout [lo, hi]
        return lo >= tf[0] and hi <= tf[-1] and not np.any((gap_to > lo) & (gap_at < hi))

    a, k = tf[0] + CV_MARGIN_S, 0
    while a + CV_WINDOWS_S[k % len(CV_WINDOWS_S)] + CV_MARGIN_S <= tf[-1]:
        w = CV_WINDOWS_S[k % len(CV_WINDOWS_S)]
        if clean(a - CV_MARGIN_S, a + w + CV_MARGIN_S):
            out |= fin & (t >= a) & (t < a + w)
            a += w + CV_SPACING_S
            k += 1
        else:
            a += 1.0
    return out


def withhold(fixes, mask: np.ndarray):
    """The fixes without those in ``mask``, the kept ones first in time order and the rest
    turned into padding (non-finite time): the same shapes, so the same compiled filter."""
    mask = np.asarray(mask, bool)
    idx = np.concatenate([np.flatnonzero(~mask), np.flatnonzero(mask)])
    out = type(fixes)(*(jnp.asarray(np.asarray(x)[idx]) for x in fixes))
    t = np.asarray(out.t).copy()
    t[t.size - int(mask.sum()) :] = np.nan
    return out._replace(t=jnp.asarray(t))


def withheld_position_nis(smooth, fixes, mask: np.ndarray, lever_b) -> tuple[float, int]:
    """Median per-axis normalised square of smoothed antenna position minus withheld fix,
    ``e_i^2 / (sigma_i^2 + R_i)`` over the fixes in ``mask`` and the three axes, over that of
    chi-square with one degree of freedom, and the number of fixes: 1 when the smoother's
    covariance across a withheld span is right."""
    m = np.asarray(mask, bool) & np.isfinite(np.asarray(fixes.t))
    if not m.any():
        return math.nan, 0
    nav = smooth.nav
    t = np.asarray(nav.t, np.float64)
    tf = np.asarray(fixes.t, np.float64)[m]
    k = np.clip(np.searchsorted(t, tf), 0, t.size - 1)
    ok = (tf >= t[0]) & (tf <= t[-1])
    k, idx = k[ok], np.flatnonzero(m)[ok]
    if not k.size:
        return math.nan, 0
    # fix minus antenna, NED at the solution (position_difference_n's first order, in NumPy:
    # a handful of array operations instead of a traced vmap per check pass)
    lat, lon, h = (np.asarray(x, np.float64)[k] for x in (nav.lat_rad, nav.lon_rad, nav.h_m))
    R_M, R_N = (np.asarray(x) for x in radii(lat))
    dlon = np.remainder(np.asarray(fixes.lon_rad)[idx] - lon + np.pi, 2.0 * np.pi) - np.pi
    d = np.column_stack([
        (np.asarray(fixes.lat_rad)[idx] - lat) * (R_M + h),
        dlon * (R_N + h) * np.cos(lat),
        -(np.asarray(fixes.h_m)[idx] - h),
    ])
    # every sample's DCM (one program per record length), then the fixes' samples on the host
    C = np.asarray(run_program("dcm_from_quat", _dcm_from_quat, nav.q_nb))[k]
    e = d - C @ np.asarray(lever_b, np.float64)
    sig = np.asarray(smooth.sigma)[k, 0:3]
    r = np.asarray(sigma3(fixes.pos_sigma_m, int(np.asarray(fixes.t).size)))[idx]
    z2 = e**2 / (sig**2 + r**2)
    # the median, not the mean: a few fixes far out (a gust, a multipath jump) must not set
    # the noise of the whole record; for a consistent model it is chi-square(1)'s median
    return float(np.median(z2) / CHI2_1_MEDIAN), int(k.size)


def scale_noise(noise, scale: float):
    """The IMU noise model with every density (white and bias random walk) scaled so that
    its variances are ``scale`` times larger."""
    q = math.sqrt(scale)
    return noise._replace(
        gyro_arw=noise.gyro_arw * q,
        accel_vrw=noise.accel_vrw * q,
        gyro_bias_rw=noise.gyro_bias_rw * q,
        accel_bias_rw=noise.accel_bias_rw * q,
    )


def process_noise_scale(run_pass, fixes, noise, lever_b) -> tuple[float, dict]:
    """One factor on the IMU process noise (variance, all densities alike), estimated from the
    record: GPS withheld in windows (:func:`cv_mask`) and the smoother's positions across them
    compared with the withheld fixes, normalised by the smoother's own sigma and the fixes'
    R (:func:`withheld_position_nis`). The factor is the smallest one tried at which that
    ratio is at most 1 (bracketed by factors of :data:`CV_BRACKET`, then bisected in log to
    within :data:`CV_TOLERANCE`: a handful of passes); raised only, like
    :func:`pdpas_jax._estimation.noise_id.innovation_scale`.

    Why: a filter fusing 5 Hz fixes sees, in its one-step innovations, only the receiver's
    fix-to-fix noise and a fifth of a second of inertial error; those pass their chi-square
    test on a ground-bench noise model. What grows across a GPS outage (vibration in flight,
    bias drift with temperature, the receiver's own slow wander) shows only over seconds, and
    the record's own withheld fixes are the measurement of it. The bench Allan figures stay
    the floor (the factor is >= 1).

    Args:
        run_pass: ``(fixes, noise) -> (forward, smooth)``, the best method's filter and
            smoother on everything else as in the final run.
        fixes: the fixes of the final run (receiver R already adapted).
        noise: the IMU :class:`NoiseSpec` of the final run.
        lever_b: (3,) antenna lever arm, m, body.

    Returns:
        ``(scale, info)``: the variance factor (1.0 where the check accepts the model or the
        record is too short for it) and the summary's block.
    """
    mask = cv_mask(np.asarray(fixes.t))
    info = {
        "source": "GPS withheld in windows of "
        + " and ".join(f"{w:g}" for w in CV_WINDOWS_S)
        + f" s ({CV_SPACING_S:g} s of fixes between): smoothed positions against them",
        "windows_fixes": int(mask.sum()),
    }
    if mask.sum() < 10:
        return 1.0, {**info, "scale": 1.0, "note": "record too short for the check"}
    thinned = withhold(fixes, mask)
    trace = []

    def ratio(s: float) -> float:
        _, smooth = run_pass(thinned, scale_noise(noise, s))
        r, _ = withheld_position_nis(smooth, fixes, mask, lever_b)
        trace.append((s, r))
        return r

    r = ratio(1.0)
    if not math.isfinite(r) or r <= math.exp(CV_TOLERANCE):
        return 1.0, {**info, "scale": 1.0, "ratio": r, "trace": trace}
    # bracket the crossing (the ratio falls as the process noise grows), then bisect in log:
    # robust where the ratio, a median over a few windows, is not smooth in the scale
    lo, hi = 0.0, None  # log scale: ratio(lo) > 1 >= ratio(hi)
    while hi is None and trace[-1][0] < CV_MAX_SCALE:
        s = min(trace[-1][0] * CV_BRACKET, CV_MAX_SCALE)
        r = ratio(s)
        if r <= 1.0:
            hi = math.log(s)
        else:
            lo = math.log(s)
    if hi is None:  # the largest scale still short: use it, and say so
        s, r = trace[-1]
        return float(s), {**info, "scale": float(s), "ratio": float(r), "trace": trace,
                          "note": "capped at CV_MAX_SCALE"}
    r_hi = trace[-1][1]
    for _ in range(CV_ITERATIONS):
        if hi - lo < 2.0 * CV_TOLERANCE or r_hi >= math.exp(-CV_TOLERANCE):
            break
        mid = 0.5 * (lo + hi)
        r = ratio(math.exp(mid))
        if r <= 1.0:
            hi, r_hi = mid, r
        else:
            lo = mid
    # the upper end of the bracket: the smallest scale tried whose sigma covers the errors
    return float(math.exp(hi)), {
        **info,
        "scale": float(math.exp(hi)),
        "ratio": float(r_hi),
        "trace": [[float(a), float(b)] for a, b in trace],
    }
