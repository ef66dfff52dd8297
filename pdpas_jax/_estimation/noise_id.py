"""Noise models when the log gives none: from a motionless span, a default, or the innovations.

Three sources, in this order of preference (the result says which was used, term by term):

1. **Allan deviation of a motionless span** (IEEE Std 952-1997; :mod:`.allan`): white noise
   (ARW, VRW) from the -1/2 slope, bias instability from the floor. White noise needs only a
   short span (``min_white_span_s``, default 2 s: at 100+ Hz the first decade of tau is
   hundreds of samples); bias instability needs the floor to lie inside the curve, which ends at
   a tenth of the span, so a span of at least ``min_bias_span_s`` (default 100 s) and a flat
   region found on the curve.
2. **A documented consumer-MEMS default** (:data:`CONSUMER_MEMS_DEFAULT`) for whatever the span
   cannot give. It is never a tactical grade: underestimating the noise of an unknown sensor
   makes the filter overconfident, overestimating it only makes it slower.
3. **Innovation-based adaptation** for the filter to call while running
   (:func:`innovation_scale`, :func:`adapt_step`): the normalised innovation squared (NIS) of
   the GPS updates, summed over a window, is chi-square with the summed degrees of freedom when
   the noise model is right; a sum far above that says the process noise is too small (flight
   vibration is much larger than the bench noise of a motionless span), and its ratio to the
   expected value is the scale factor to apply to the process noise. For the GPS measurement
   noise, :func:`measurement_noise_scale` tests the NIS of a whole pass against its chi-square
   band and gives one bounded scale on R (the best method lowers a receiver's conservative
   stated sigma with it).

Motionless spans are found by :func:`find_motionless`: windows whose gyro and accelerometer
scatter and gyro mean are small and whose mean specific force is gravity's.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._core.errors import DropError
from .._core.state import Imu
from .allan import allan_deviation, noise_from_allan

__all__ = [
    "CONSUMER_MEMS_DEFAULT",
    "NisAdapter",
    "NoiseModel",
    "adapt_step",
    "estimate_noise",
    "find_motionless",
    "innovation_scale",
    "measurement_noise_scale",
]

DEG = math.pi / 180.0
G0 = 9.80665


class NoiseModel(NamedTuple):
    """IMU noise terms and where they came from (SI units; one number per sensor, the largest
    axis)."""

    gyro_arw_rad_rt_s: float  # rad/sqrt(s) (x 180/pi x 60 -> deg/sqrt(h))
    accel_vrw_m_s_rt_s: float  # m/s/sqrt(s) (x 60 -> m/s/sqrt(h))
    gyro_bias_instability_rad_s: float  # rad/s (x 180/pi x 3600 -> deg/h)
    accel_bias_instability_m_s2: float  # m/s^2 (/ 9.80665e-3 -> mg)
    source: str  # "allan", "allan+default" (white from the span, bias terms default), "default"
    white_source: str  # "allan", "allan-short-tau" or "default"
    bias_source: str  # "allan" or "default"
    span: tuple[int, int] | None  # [start, stop) IMU sample indices of the span used, or None
    span_s: float  # its length, s (0 without one)
    note: str  # why a default was used, if one was

    def as_imu_settings(self) -> dict[str, float]:
        """The terms in the drop's ``[imu]`` units (``drop.toml`` keys)."""
        return {
            "gyro_arw_deg_rt_h": self.gyro_arw_rad_rt_s / DEG * 60.0,
            "accel_vrw_m_s_rt_h": self.accel_vrw_m_s_rt_s * 60.0,
            "gyro_bias_instability_deg_h": self.gyro_bias_instability_rad_s / DEG * 3600.0,
            "accel_bias_instability_mg": self.accel_bias_instability_m_s2 / (G0 * 1e-3),
        }


# Consumer-grade MEMS (smartphone / autopilot-board parts: InvenSense MPU-6000/ICM-206xx,
# Bosch BMI055/BMI088 class). Datasheet noise densities 0.004-0.01 deg/s/rt(Hz) and
# 75-400 ug/rt(Hz), i.e. 0.25-0.6 deg/rt(h) and 0.05-0.24 m/s/rt(h); the upper end is taken.
# Bias instabilities of such parts are 5-30 deg/h and 0.05-0.3 mg (Allan floors reported in
# the literature, e.g. El-Sheimy, Hou and Niu, IEEE TIM 57(1), 2008); again the upper end.
# These are the simulator's "consumer" preset values (pdpas_jax IMU_PRESETS["consumer"]:
# 0.6 deg/rt(h), 0.18 m/s/rt(h), 20 deg/h, 0.3 mg); a test keeps the two equal.
CONSUMER_MEMS_DEFAULT = NoiseModel(
    gyro_arw_rad_rt_s=0.6 * DEG / 60.0,
    accel_vrw_m_s_rt_s=0.18 / 60.0,
    gyro_bias_instability_rad_s=20.0 * DEG / 3600.0,
    accel_bias_instability_m_s2=0.3 * G0 * 1e-3,
    source="default",
    white_source="default",
    bias_source="default",
    span=None,
    span_s=0.0,
    note="consumer-MEMS default",
)


def _rows(imu: Imu):
    t = np.asarray(imu.t, np.float64)
    dth = np.asarray(imu.dtheta_b, np.float64)
    dv = np.asarray(imu.dv_b, np.float64)
    n = t.size
    if n < 3 or dth.shape != (n, 3) or dv.shape != (n, 3):
        raise DropError(f"IMU arrays must be (N,), (N, 3), (N, 3) with N >= 3; got {t.shape}, "
                        f"{dth.shape}, {dv.shape}", file="imu.csv")
    dt = np.diff(t)
    bad = np.flatnonzero(~(dt > 0))
    if bad.size:
        raise DropError("IMU times must increase", file="imu.csv", column="t", row=int(bad[0]) + 1)
    # rates of rows 1.. (row 0 describes the interval before the record)
    return t, dt, dth[1:] / dt[:, None], dv[1:] / dt[:, None]


def find_motionless(
    imu: Imu,
    *,
    window_s: float = 0.5,
    gyro_std_max_rad_s: float = 0.02,
    gyro_mean_max_rad_s: float = 0.05,
    accel_std_max_m_s2: float = 0.2,
    gravity_tolerance_m_s2: float = 0.5,
    min_span_s: float = 1.0,
):
    """The longest motionless span of a record.

    The record is cut into windows of ``window_s``; a window is motionless when, on every axis,
    the gyro rate's standard deviation is below ``gyro_std_max_rad_s`` and its mean below
    ``gyro_mean_max_rad_s`` (a consumer gyro's turn-on bias is ~0.02 rad/s; handling or a
    running rotor shows 0.1+ rad/s), the specific force's standard deviation is below
    ``accel_std_max_m_s2``, and the mean specific-force magnitude is within
    ``gravity_tolerance_m_s2`` of 9.80665 m/s^2. Thresholds are per sample at the record's own
    rate: they suit 50-1000 Hz consumer and tactical sensors, whose bench noise is far below
    them.

    Args:
        imu: :class:`~pdpas_jax.Imu` increments.
        window_s: window length, s.
        gyro_std_max_rad_s, gyro_mean_max_rad_s, accel_std_max_m_s2, gravity_tolerance_m_s2:
            the thresholds above.
        min_span_s: shortest span returned, s.

    Returns:
        ``(start, stop)`` IMU sample indices (``[start, stop)``; the increments of rows
        ``start+1 .. stop-1`` lie inside it), or None if no span of ``min_span_s`` exists.
    """
    t, dt, w, f = _rows(imu)
    dt_nom = float(np.median(dt))
    k = max(2, int(round(window_s / dt_nom)))
    nw = w.shape[0] // k
    if nw == 0:
        return None
    ww = w[: nw * k].reshape(nw, k, 3)
    ff = f[: nw * k].reshape(nw, k, 3)
    gaps = (dt[: nw * k].reshape(nw, k) > 5 * dt_nom).any(axis=1)
    still = (
        np.all(ww.std(axis=1) < gyro_std_max_rad_s, axis=1)
        & np.all(np.abs(ww.mean(axis=1)) < gyro_mean_max_rad_s, axis=1)
        & np.all(ff.std(axis=1) < accel_std_max_m_s2, axis=1)
        & (np.abs(np.linalg.norm(ff.mean(axis=1), axis=1) - G0) < gravity_tolerance_m_s2)
        & ~gaps
    )
    best, best_len, i = None, 0, 0
    while i < nw:
        if still[i]:
            j = i
            while j < nw and still[j]:
                j += 1
            if j - i > best_len:
                best, best_len = (i, j), j - i
            i = j
        else:
            i += 1
    if best is None:
        return None
    # window i covers rate rows i*k .. (i+1)*k-1, i.e. samples i*k .. (i+1)*k of t
    start, stop = best[0] * k, best[1] * k + 1
    if t[stop - 1] - t[start] < min_span_s:
        return None
    return start, stop


def _white(series: np.ndarray, dt: float) -> tuple[float, str]:
    taus, adev = allan_deviation(series, dt)
    values, how = [], "allan"
    for axis in range(series.shape[1]):
        white = math.nan
        if taus.size >= 3:
            white = noise_from_allan(taus, adev[:, axis]).white
        if not math.isfinite(white):
            # no -1/2 run (a low-pass filtered sensor at short tau): white-noise reading of the
            # shortest cluster, adev(tau) = N / sqrt(tau)
            white = float(adev[0, axis] * math.sqrt(taus[0]))
            how = "allan-short-tau"
        values.append(white)
    return max(values), how


def _bias(series: np.ndarray, dt: float) -> float:
    taus, adev = allan_deviation(series, dt)
    values = []
    for axis in range(series.shape[1]):
        a = noise_from_allan(taus, adev[:, axis])
        # the floor must be a real flat region inside the curve, not its end
        if not (a.tau_bias_instability < 0.8 * taus[-1]) or not math.isfinite(a.bias_instability):
            return math.nan
        values.append(a.bias_instability)
    return max(values)


def estimate_noise(
    imu: Imu,
    span: tuple[int, int] | None = None,
    *,
    min_white_span_s: float = 2.0,
    min_bias_span_s: float = 100.0,
    default: NoiseModel = CONSUMER_MEMS_DEFAULT,
    **find_kwargs,
) -> NoiseModel:
    """IMU noise terms from a motionless span, falling back term by term to a default.

    Args:
        imu: :class:`~pdpas_jax.Imu` increments.
        span: ``[start, stop)`` sample indices of a motionless span; None: found with
            :func:`find_motionless` (``find_kwargs`` are passed on).
        min_white_span_s: shortest span for the white-noise terms, s.
        min_bias_span_s: shortest span for the bias-instability terms, s.
        default: the fallback (default: :data:`CONSUMER_MEMS_DEFAULT`).

    Returns:
        :class:`NoiseModel` with ``source``: ``"allan"`` (all terms from the span),
        ``"allan+default"`` (white noise from the span, bias instability from the default) or
        ``"default"``, and a ``note`` saying why.
    """
    t = np.asarray(imu.t, np.float64)
    if span is None:
        span = find_motionless(imu, **find_kwargs)
    if span is None:
        return default._replace(note="no motionless span found: consumer-MEMS default used")
    start, stop = int(span[0]), int(span[1])
    if not (0 <= start < stop <= t.size and stop - start >= 3):
        raise ValueError(f"span must be [start, stop) within 0..{t.size}, got {span}")
    length = float(t[stop - 1] - t[start])
    sub = Imu(t=t[start:stop], dtheta_b=np.asarray(imu.dtheta_b)[start:stop],
              dv_b=np.asarray(imu.dv_b)[start:stop])
    _, dt, w, f = _rows(sub)
    dt_nom = float(np.median(dt))
    if length < min_white_span_s:
        return default._replace(
            span=(start, stop), span_s=length,
            note=f"motionless span of {length:.2f} s is shorter than {min_white_span_s:g} s: "
                 "consumer-MEMS default used")
    arw, how_g = _white(w, dt_nom)
    vrw, how_a = _white(f, dt_nom)
    white_source = "allan" if how_g == how_a == "allan" else "allan-short-tau"
    bg = ba = math.nan
    if length >= min_bias_span_s:
        bg, ba = _bias(w, dt_nom), _bias(f, dt_nom)
    if math.isfinite(bg) and math.isfinite(ba):
        return NoiseModel(arw, vrw, bg, ba, "allan", white_source, "allan", (start, stop), length,
                          f"all terms from the Allan deviation of a {length:.1f} s span")
    why = (f"shorter than {min_bias_span_s:g} s" if length < min_bias_span_s
           else "no flat region on its Allan curve")
    return NoiseModel(
        arw, vrw, default.gyro_bias_instability_rad_s, default.accel_bias_instability_m_s2,
        "allan+default", white_source, "default", (start, stop), length,
        f"white noise from the Allan deviation of a {length:.1f} s motionless span; bias "
        f"instability from the consumer-MEMS default (span {why})")


# --- innovation-based adaptation -------------------------------------------------------------


def _chi2_quantile(dof, z):
    # Wilson-Hilferty approximation of the chi-square quantile at standard-normal z
    dof = jnp.maximum(dof, 1e-9)
    a = 2.0 / (9.0 * dof)
    return dof * (1.0 - a + z * jnp.sqrt(a)) ** 3


def innovation_scale(nis, dof, window: int = 50, z: float = 1.96, max_scale: float = 100.0):
    """Process-noise scale factor from the innovations of the last ``window`` updates.

    Over a sliding window of steps, ``sum(nis)`` is chi-square with ``sum(dof)`` degrees of
    freedom when the filter's noise model is right. Where the sum is above the upper
    ``z``-quantile (1.96: 97.5 %), the scale is ``sum(nis) / sum(dof)`` (the filter is
    overconfident: scale its process noise up); otherwise 1. Never below 1: the bench noise of a
    motionless span or a default is the floor, and lowering it from a few innovations would make
    the filter overconfident.

    Args:
        nis: (N,) normalised innovation squared per step (0 where there was no update), e.g.
            ``FilterOutput.updates.nis[:, k]``.
        dof: (N,) measurement rows of that update (0 where none).
        window: number of steps in the window (steps, not updates).
        z: standard-normal quantile of the test.
        max_scale: upper bound of the scale.

    Returns:
        (N,) scale factor >= 1 at each step, from the window ending there (causal).
    """
    nis = jnp.asarray(nis, jnp.float64)
    dof = jnp.asarray(dof, jnp.float64)
    c_nis = jnp.concatenate([jnp.zeros(1), jnp.cumsum(nis)])
    c_dof = jnp.concatenate([jnp.zeros(1), jnp.cumsum(dof)])
    k = jnp.arange(1, nis.shape[0] + 1)
    lo = jnp.maximum(k - window, 0)
    s_nis = c_nis[k] - c_nis[lo]
    s_dof = c_dof[k] - c_dof[lo]
    high = (s_dof > 0) & (s_nis > _chi2_quantile(s_dof, z))
    ratio = s_nis / jnp.maximum(s_dof, 1.0)
    return jnp.where(high, jnp.clip(ratio, 1.0, max_scale), 1.0)


class MeasurementScale(NamedTuple):
    """Scale of a measurement-noise covariance from a pass's innovations
    (:func:`measurement_noise_scale`)."""

    scale: float  # factor on R (variance): 1.0 where the test accepts the stated R
    ratio: float  # sum(nis) / sum(dof) over the updates used (nan without any)
    dof: int  # measurement rows summed
    rejected: bool  # the two-sided chi-square test rejected the stated R


def measurement_noise_scale(
    nis, dof, z: float = 3.0, min_scale: float = 0.01, max_scale: float = 100.0
) -> MeasurementScale:
    """A constant scale on a measurement's noise covariance R from the normalised innovations
    of a filter pass over the whole record (Mehra 1970's innovation-based adaptation, reduced
    to one factor per measurement type).

    With the right R (and the filter's own P), ``sum(nis)`` over the updates is chi-square with
    ``sum(dof)`` degrees of freedom. Where it lies outside the two-sided ``z``-quantiles
    (3.0: 0.13 % each side) the stated R is inconsistent with the data and the scale is
    ``sum(nis) / sum(dof)``, clipped to ``[min_scale, max_scale]``; otherwise 1. Unlike
    :func:`innovation_scale` (process noise, never lowered) the scale may go below 1: a
    receiver's stated accuracy is often conservative, and an R several times too large makes the
    filter average the fixes as if they were that noisy. ``nis / dof`` over-estimates the scale
    of R by the share of ``H P H^T`` in the innovation covariance, so a scale below 1 is on the
    conservative side.

    Args:
        nis: (M,) normalised innovation squared per update (0 where none).
        dof: (M,) its measurement rows (0: none).
        z: standard-normal quantile of the two-sided test.
        min_scale, max_scale: bounds of the scale (variance).

    Returns:
        :class:`MeasurementScale`.
    """
    nis = np.asarray(nis, np.float64)
    dof = np.asarray(dof, np.float64)
    use = (dof > 0) & np.isfinite(nis)
    n_dof = float(dof[use].sum())
    if n_dof <= 0:
        return MeasurementScale(1.0, math.nan, 0, False)
    total = float(nis[use].sum())
    lo = float(_chi2_quantile(n_dof, -z))
    hi = float(_chi2_quantile(n_dof, z))
    ratio = total / n_dof
    rejected = not lo <= total <= hi
    scale = float(np.clip(ratio, min_scale, max_scale)) if rejected else 1.0
    return MeasurementScale(scale, ratio, int(n_dof), rejected)


class NisAdapter(NamedTuple):
    """State of the recursive adaptation (:func:`adapt_step`): exponentially weighted sums."""

    sum_nis: jax.Array  # ()
    sum_dof: jax.Array  # ()

    @staticmethod
    def init() -> NisAdapter:
        return NisAdapter(jnp.zeros(()), jnp.zeros(()))


def adapt_step(state: NisAdapter, nis, dof, forgetting: float = 0.98, z: float = 1.96,
               max_scale: float = 100.0):
    """One step of recursive innovation-based adaptation, for use inside a filter's scan.

    ``sum_nis`` and ``sum_dof`` decay by ``forgetting`` per update (an effective window of
    ``1 / (1 - forgetting)`` updates) and the scale is that of :func:`innovation_scale` on them.
    Steps without an update (``dof = 0``) leave the state unchanged.

    Args:
        state: :class:`NisAdapter`.
        nis: () normalised innovation squared of this step's update.
        dof: () its measurement rows (0: no update).
        forgetting: per-update decay factor in (0, 1).
        z, max_scale: as in :func:`innovation_scale`.

    Returns:
        ``(state, scale)``: the new state and the process-noise scale factor (>= 1).
    """
    has = jnp.asarray(dof) > 0
    f = jnp.where(has, forgetting, 1.0)
    s_nis = f * state.sum_nis + jnp.where(has, nis, 0.0)
    s_dof = f * state.sum_dof + jnp.where(has, dof, 0.0)
    high = (s_dof > 0) & (s_nis > _chi2_quantile(s_dof, z))
    scale = jnp.where(high, jnp.clip(s_nis / jnp.maximum(s_dof, 1e-9), 1.0, max_scale), 1.0)
    return NisAdapter(s_nis, s_dof), scale
