"""Parachute performance of one drop, as a test range reports it (``summary.json["performance"]``).

From the solution trajectory (the contract's ``trajectory.csv`` columns, ``t`` relative to the
drop's epoch), the IMU's specific force and the detected `Events`:

* exit time, opening shock time and peak (g), inflation time;
* the start of the steady descent (time and height), the steady descent rate and the same
  corrected to the standard sea-level air density (the airdrop convention);
* the oscillation (swing) amplitude of the load under the canopy;
* the ground-relative glide ratio, ground track and heading (meaningful for guided systems);
* impact speed and attitude.

The opening is measured on the specific force ``f_b = dv_b / dt`` filtered, per axis, by a
4th-order Butterworth low-pass at `OPENING_CUTOFF_HZ` (10 Hz) run forwards and backwards
(``scipy.signal.sosfiltfilt`` with ``butter(4, ..., output="sos")``: zero phase, effective 8th
order, -6 dB at the cutoff; computed here in NumPy, equal to SciPy's to round-off, because
importing ``scipy.signal`` costs every ``pdpas process`` a second). Ranges
filter load-cell and accelerometer records of openings at 10-20 Hz: the opening force is a
pulse of 0.3-2 s, which that filter passes unchanged while it removes structural vibration and
sensor noise. The magnitude ``|f|`` is taken after filtering (filtering the magnitude would
rectify the noise first and bias the peak up).

Heights: the trajectory's ellipsoidal height stands in for the geopotential height of the
standard atmosphere (no geoid model is carried: the undulation, tens of metres, changes the
density by ~0.3 % and the corrected rate by ~0.15 %).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .._core.state import Imu
from .._data.drop import Drop
from .._estimation.events import G0, Events

__all__ = [
    "OPENING_CUTOFF_HZ",
    "TIME_KEYS",
    "RHO0_KG_M3",
    "isa_density",
    "filtered_specific_force",
    "opening_metrics",
    "steady_descent",
    "swing_angle_deg",
    "parachute_performance",
]

OPENING_CUTOFF_HZ = 10.0  # low-pass cutoff of the opening-shock measurement, Hz
RHO0_KG_M3 = 1.225  # ISA sea-level air density, kg/m^3

# ISA (ICAO Doc 7488 / US Standard Atmosphere 1976) constants
_T0_K = 288.15  # sea-level temperature, K
_P0_PA = 101325.0  # sea-level pressure, Pa
_LAPSE_K_M = 0.0065  # troposphere temperature lapse rate, K/m
_R_AIR = 287.05287  # specific gas constant of dry air, J/(kg K)
_H_TROPOPAUSE_M = 11000.0  # m
_T11_K = _T0_K - _LAPSE_K_M * _H_TROPOPAUSE_M  # 216.65 K, the isothermal layer to 20 km

# The steady descent: the 2 s moving mean of vd stays within this fraction of the descent's
# reference rate (its median over the second half of the canopy phase).
STEADY_BAND = 0.10
STEADY_WINDOW_S = 2.0
IMPACT_GUARD_S = 1.0  # the last second before impact is left out (flare, ground effect)

#: The keys of `parachute_performance` that are times (reported on the clock ``t + epoch``).
TIME_KEYS = (
    "exit_t",
    "opening_shock_t",
    "opening_onset_t",
    "inflated_t",
    "steady_descent_start_t",
    "steady_descent_end_t",
    "impact_t",
)


def isa_density(h_m):
    """ISA air density, kg/m^3, at geopotential height ``h_m`` (m), 0-20 km.

    Troposphere: ``T = T0 - L h``, ``p = p0 (T/T0)^(g0/(L R))``; above 11 km the isothermal layer
    ``p = p11 exp(-g0 (h - 11 km) / (R T11))``; ``rho = p / (R T)``. Below sea level the
    troposphere law is continued.

    Args:
        h_m: height(s), m (array-like).

    Returns:
        Density, kg/m^3, the shape of ``h_m``; 1.2250 at 0 m, 0.7364 at 5 km.
    """
    h = np.asarray(h_m, dtype=np.float64)
    expo = G0 / (_LAPSE_K_M * _R_AIR)
    t_tropo = _T0_K - _LAPSE_K_M * np.minimum(h, _H_TROPOPAUSE_M)
    p_tropo = _P0_PA * (t_tropo / _T0_K) ** expo
    p11 = _P0_PA * (_T11_K / _T0_K) ** expo
    p_strat = p11 * np.exp(-G0 * (h - _H_TROPOPAUSE_M) / (_R_AIR * _T11_K))
    above = h > _H_TROPOPAUSE_M
    p = np.where(above, p_strat, p_tropo)
    temp = np.where(above, _T11_K, t_tropo)
    return p / (_R_AIR * temp)


def _imu_specific_force(imu: Imu | Drop) -> tuple[np.ndarray, np.ndarray]:
    """``(t, f_b)``: (N,) s and (N, 3) m/s^2, body FRD, from increments or a drop's table."""
    if isinstance(imu, Drop):
        t, _, f = imu.imu_arrays()
        if imu.settings.imu_kind == "rates":
            return t, f
        dv = f
    else:
        t = np.asarray(imu.t, dtype=np.float64)
        dv = np.asarray(imu.dv_b, dtype=np.float64)
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0]))
    return t, dv / dt[:, None]


def butter_lowpass_sos(order: int, cutoff_hz: float, fs: float) -> np.ndarray:
    """Second-order sections of the digital Butterworth low-pass (``scipy.signal.butter(order,
    cutoff_hz, fs=fs, output="sos")``, the same filter; each section scaled to unit DC gain).

    Analog prototype poles ``-exp(i pi (2k - order + 1) / (2 order))`` at the pre-warped
    cutoff, the bilinear transform (all zeros at ``z = -1``); conjugate pole pairs make the
    sections (an odd order's real pole a first-order section, ``b2 = a2 = 0``).

    Returns:
        (ceil(order / 2), 6) ``[b0, b1, b2, 1, a1, a2]`` per section.
    """
    if order < 1 or not 0.0 < cutoff_hz < 0.5 * fs:
        raise ValueError(f"need order >= 1 and 0 < cutoff ({cutoff_hz} Hz) < fs / 2 ({fs} Hz)")
    warped = 4.0 * math.tan(math.pi * cutoff_hz / fs)  # the pre-warped cutoff, fs_design = 2
    p = warped * -np.exp(1j * np.pi * np.arange(-order + 1, order, 2) / (2 * order))
    p_z = (4.0 + p) / (4.0 - p)  # bilinear transform at fs_design = 2
    sections = []
    for z in p_z[p_z.imag > 0]:  # one of each conjugate pair
        a = np.array([1.0, -2.0 * z.real, abs(z) ** 2])
        sections.append(np.concatenate([np.array([1.0, 2.0, 1.0]) * a.sum() / 4.0, a]))
    if order % 2:
        r = p_z[np.argmin(np.abs(p_z.imag))].real
        a = np.array([1.0, -r, 0.0])
        sections.append(np.concatenate([np.array([1.0, 1.0, 0.0]) * a.sum() / 2.0, a]))
    return np.array(sections)


def _linear_recurrence(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``w[n] = A @ w[n-1] + v[n]`` (``w[-1] = 0``) for (N, 2, C) ``v``, by prefix doubling
    (log2 N vectorised steps instead of a Python loop over samples). Powers of ``A`` below
    1e-30 are dropped (the filter is stable: their terms are far below round-off)."""
    w0, w1 = v[:, 0].copy(), v[:, 1].copy()
    P = A.copy()
    shift = 1
    n = w0.shape[0]
    while shift < n and np.abs(P).max() > 1e-30:
        u0, u1 = w0[:-shift], w1[:-shift]
        w0[shift:], w1[shift:] = (
            w0[shift:] + (P[0, 0] * u0 + P[0, 1] * u1),
            w1[shift:] + (P[1, 0] * u0 + P[1, 1] * u1),
        )
        P = P @ P
        shift *= 2
    return np.stack([w0, w1], axis=1)


def _section_filter(sec: np.ndarray, x: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """One section (transposed direct form II, as ``scipy.signal.sosfilt``) over (N, C) ``x``
    from the steady state of a constant input ``x0`` (C,) (``sosfilt_zi``; unit DC gain)."""
    b0, b1, b2, _, a1, a2 = sec
    A = np.array([[-a1, 1.0], [-a2, 0.0]])
    B = np.array([b1 - a1 * b0, b2 - a2 * b0])
    s0 = np.array([1.0 - b0, b2 - a2])[:, None] * x0[None, :]  # (2, C) steady state
    v = B[None, :, None] * x[:, None, :]  # (N, 2, C): s[n+1] = A s[n] + B x[n]
    v[0] += A @ s0
    w = _linear_recurrence(A, v)  # w[n] = s[n + 1]
    s = np.concatenate([s0[None, 0], w[:-1, 0]])  # (N, C) the first state entering each y[n]
    return b0 * x + s


def sosfiltfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Zero-phase filtering of (N, C) ``x`` along axis 0, as ``scipy.signal.sosfiltfilt(sos,
    x, axis=0)`` (odd extension of ``3 (2 sections + 1)`` samples, steady-state initial
    states), for sections of unit DC gain (:func:`butter_lowpass_sos`)."""
    x = np.asarray(x, np.float64)
    ntaps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    edge = 3 * ntaps
    if x.shape[0] <= edge:
        raise ValueError(f"need more than {edge} samples to filter, got {x.shape[0]}")
    y = np.concatenate([2 * x[:1] - x[edge:0:-1], x, 2 * x[-1:] - x[-2 : -edge - 2 : -1]], axis=0)
    for _ in range(2):  # forwards, then backwards over the forward pass's output
        # Sections of unit DC gain pass a constant unchanged: filtering the departure from
        # the first sample keeps a large offset (1 g of specific force) out of the
        # prefix sums' round-off.
        y0 = y[0].copy()
        y = y - y0
        for sec in sos:
            y = _section_filter(sec, y, np.zeros_like(y0))
        y = (y + y0)[::-1]
    return y[edge:-edge]


def filtered_specific_force(
    t: np.ndarray, f_b: np.ndarray, cutoff_hz: float = OPENING_CUTOFF_HZ, fs: float | None = None
) -> np.ndarray:
    """``|f_b|`` in g after the zero-phase Butterworth low-pass of the module docstring.

    Args:
        t: (N,) s, sample times (nominally uniform; the rate is ``1 / median(dt)``).
        f_b: (N, 3) m/s^2, specific force, body FRD.
        cutoff_hz: the low-pass cutoff, Hz (at or above the Nyquist frequency: no filtering).
        fs: the sample rate, Hz (default ``1 / median(dt)`` of ``t``; a span of a record is
            filtered at its whole record's rate).

    Returns:
        (N,) the filtered magnitude, g (``G0`` = 9.80665 m/s^2).
    """
    fs = 1.0 / float(np.median(np.diff(t))) if fs is None else fs
    if cutoff_hz < 0.5 * fs and len(t) > 30:
        f_b = sosfiltfilt(butter_lowpass_sos(4, cutoff_hz, fs), f_b)
    return np.linalg.norm(f_b, axis=1) / G0


def opening_metrics(
    t: np.ndarray, f_g: np.ndarray, exit_t: float, window_s: float = 20.0
) -> dict | None:
    """Opening shock time and peak, line-stretch onset, end of inflation.

    * peak: the largest filtered ``|f|`` within ``window_s`` after exit (the window of
      `pdpas_jax._estimation.events.detect_opening`);
    * onset (line stretch): walking back from the peak down its rising edge to the last local
      minimum of ``|f|`` (the free-fall level just before the snatch);
    * inflated: the first time after the peak that ``|f|`` falls to 1 g: the canopy has
      decelerated the system to its equilibrium descent, the end of the filling process as
      the accelerometer sees it (the simulator's "full open" time lies within ~0.3 s of it);
    * inflation time = inflated - onset.

    Args:
        t: (N,) s; f_g: (N,) filtered ``|f|``, g; exit_t: s.

    Returns:
        ``{"opening_shock_t", "opening_peak_g", "opening_onset_t", "inflated_t",
        "inflation_time_s"}`` (the last two None when ``|f|`` never returns to 1 g), or None
        when the window holds no sample.
    """
    idx = np.flatnonzero((t > exit_t) & (t < exit_t + window_s))
    if idx.size == 0:
        return None
    k = int(idx[np.argmax(f_g[idx])])
    j = k
    while j > idx[0] and f_g[j - 1] <= f_g[j]:
        j -= 1
    after = np.flatnonzero((np.arange(f_g.size) > k) & (f_g <= 1.0))
    inflated = float(t[after[0]]) if after.size else None
    return {
        "opening_shock_t": float(t[k]),
        "opening_peak_g": float(f_g[k]),
        "opening_onset_t": float(t[j]),
        "inflated_t": inflated,
        "inflation_time_s": None if inflated is None else inflated - float(t[j]),
    }


#: s of record filtered on either side of the opening's span (`opening_from_record`): the
#: low-pass's start-up transient decays with its slowest pole, time constant
#: ``1 / (2 pi fc sin(pi / 8))`` = 0.042 s at 10 Hz at any sample rate (radius 0.888 a sample
#: at 200 Hz): over 3 s by e^-72, far below round-off.
OPENING_PAD_S = 3.0


def opening_from_record(
    t: np.ndarray,
    f_b: np.ndarray,
    exit_t: float,
    cutoff_hz: float = OPENING_CUTOFF_HZ,
    window_s: float = 20.0,
) -> dict | None:
    """:func:`opening_metrics` of the filtered ``|f|`` of the whole record, computed on the
    span it reads only: ``window_s`` after exit and on to the return to 1 g, with
    `OPENING_PAD_S` either side (the span grows until that return lies inside it, or is the
    record). Equal to filtering the whole record to round-off, at a small fraction of the
    cost on a long record (a 10-minute 200 Hz drop: 120,000 samples filtered for ~20 s)."""
    fs = 1.0 / float(np.median(np.diff(t)))
    a = int(np.searchsorted(t, exit_t - OPENING_PAD_S))
    span_s = window_s + OPENING_PAD_S
    while cutoff_hz < 0.5 * fs and a > 0:
        b = int(np.searchsorted(t, exit_t + span_s))
        if b >= t.size:
            break  # a span reaching the record's end: the whole record, as before
        tt = t[a:b]
        f_g = filtered_specific_force(tt, f_b[a:b], cutoff_hz, fs)
        op = opening_metrics(tt, f_g, exit_t, window_s)
        if op is None or (
            op["inflated_t"] is not None and op["inflated_t"] < tt[-1] - OPENING_PAD_S
        ):
            return op
        span_s *= 2.0
    return opening_metrics(t, filtered_specific_force(t, f_b, cutoff_hz), exit_t, window_s)


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    kernel = np.ones(max(1, n))
    return np.convolve(x, kernel, mode="same") / np.convolve(np.ones_like(x), kernel, mode="same")


def steady_descent(
    t: np.ndarray, vd: np.ndarray, t_from: float, t_impact: float
) -> tuple[float, float] | None:
    """The steady-descent span ``(start, end)``, s.

    The reference rate is the median of ``vd`` over the second half of ``[t_from, end]``, where
    ``end = t_impact - IMPACT_GUARD_S``; the start is the first time from which the
    ``STEADY_WINDOW_S`` moving mean of ``vd`` stays within ``STEADY_BAND`` (10 %) of that rate up
    to ``end`` (the pendulum's and the gusts' fluctuations average out over the window; the
    deceleration after inflation does not).

    Args:
        t: (N,) s; vd: (N,) m/s, down velocity; t_from: s, the search start (end of inflation);
        t_impact: s.

    Returns:
        ``(start, end)`` or None when the span holds fewer than ``STEADY_WINDOW_S`` of data.
    """
    end = t_impact - IMPACT_GUARD_S
    sel = np.flatnonzero((t >= t_from) & (t <= end))
    if sel.size < 3 or t[sel[-1]] - t[sel[0]] < 2 * STEADY_WINDOW_S:
        return None
    tt, v = t[sel], vd[sel]
    ref = float(np.median(v[tt >= 0.5 * (tt[0] + tt[-1])]))
    n = int(round(STEADY_WINDOW_S / float(np.median(np.diff(tt)))))
    outside = np.flatnonzero(np.abs(_moving_mean(v, n) - ref) > STEADY_BAND * abs(ref))
    k = 0 if outside.size == 0 else int(outside[-1]) + 1
    if k >= tt.size - 1 or tt[-1] - tt[k] < STEADY_WINDOW_S:
        return None
    return float(tt[k]), float(tt[-1])


def _dcm_from_rpy_deg(roll, pitch, yaw) -> np.ndarray:
    """(N, 3, 3) C_nb = Rz(yaw) Ry(pitch) Rx(roll) from degrees (numpy, float64)."""
    r, p, y = (np.radians(np.asarray(a, dtype=np.float64)) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def swing_angle_deg(traj: pd.DataFrame, u_b: np.ndarray) -> np.ndarray:
    """Angle between the load's suspension axis and the local vertical, deg.

    Args:
        traj: the trajectory (``roll_deg, pitch_deg, yaw_deg``), N rows.
        u_b: (3,) the suspension axis in body FRD, pointing up the risers (towards the canopy).

    Returns:
        (N,) deg: ``acos(-(C_nb u_b)_d)``, 0 when the load hangs plumb.
    """
    C_nb = _dcm_from_rpy_deg(traj["roll_deg"], traj["pitch_deg"], traj["yaw_deg"])
    u = np.asarray(u_b, dtype=np.float64)
    up_n = C_nb @ (u / np.linalg.norm(u))
    return np.degrees(np.arccos(np.clip(-up_n[:, 2], -1.0, 1.0)))


def _at(traj: pd.DataFrame, t: float, col: str) -> float:
    return float(np.interp(t, traj["t"].to_numpy(), traj[col].to_numpy()))


def _angle_at(traj: pd.DataFrame, t: float, col: str, wrap: float) -> float:
    """An angle column interpolated across its wrap; in [-180, 180) or [0, 360) deg."""
    a = np.unwrap(np.radians(traj[col].to_numpy(dtype=np.float64)))
    x = float(np.degrees(np.interp(t, traj["t"].to_numpy(), a)))
    return x % 360.0 if wrap == 360.0 else (x + 180.0) % 360.0 - 180.0


def _circular_mean_deg(a_deg: np.ndarray) -> float:
    a = np.radians(a_deg)
    return float(np.degrees(np.arctan2(np.mean(np.sin(a)), np.mean(np.cos(a)))) % 360.0)


def parachute_performance(
    traj: pd.DataFrame,
    imu: Imu | Drop,
    events: Events,
    *,
    exit_t: float | None = None,
    impact_t: float | None = None,
    epoch: float = 0.0,
    cutoff_hz: float = OPENING_CUTOFF_HZ,
) -> dict:
    """The drop's parachute performance (``summary.json["performance"]``).

    How each number is found (times ``t`` relative; reported as ``t + epoch``):

    * ``exit_t``: the stated exit (``[time] exit``) when given, else the detected one
      (`Events.exit`: the onset of the fall of ``|f|`` or of the rise of the body rate).
    * ``opening_shock_t``, ``opening_peak_g``: the peak of the filtered ``|f|`` (module
      docstring: 10 Hz zero-phase Butterworth) within 20 s after exit; ``opening_onset_t`` the
      start of its rising edge (line stretch); ``inflated_t`` the first return of ``|f|`` to 1 g;
      ``inflation_time_s = inflated_t - opening_onset_t`` (`opening_metrics`).
    * ``steady_descent_start_t``/``_end_t``: `steady_descent` from ``inflated_t`` (the opening
      peak when ``|f|`` never returns to 1 g) to impact less 1 s;
      ``steady_descent_start_h_m`` the ellipsoidal height and ``steady_descent_start_agl_m`` the
      height above the tangent-plane origin (``-d``) there.
    * ``steady_descent_rate_m_s``: the mean of ``vd`` over the span (``_sd_m_s`` its standard
      deviation); ``steady_descent_rate_sea_level_m_s``: the mean of
      ``vd * sqrt(rho(h) / rho0)`` over the span, ``rho`` the ISA density (`isa_density`) at the
      measured height, ``rho0`` = 1.225 kg/m^3 (equilibrium descent, ``W = 1/2 rho v^2 CdS``,
      gives ``v ~ rho^-1/2``); ``air_density_kg_m3`` the span's mean density.
    * ``oscillation_amplitude_deg``: the suspension axis ``u_b`` is the direction of the mean
      specific force over the span in body axes (under canopy the riser tension dominates it,
      and it is fixed in the load whatever the rigging and IMU mounting); the swing angle is that
      axis' angle from the vertical (`swing_angle_deg`); the amplitude is its 95th percentile
      over the span (a conical swing holds its amplitude, a planar one reaches it twice a
      period; the percentile is robust to a single jolt). ``oscillation_max_deg`` its maximum.
    * ``glide_ratio``: mean horizontal ground speed over mean ``vd`` over the span (ground
      relative, wind included: for a round canopy it is the drift ratio);
      ``ground_track_deg`` the direction of the mean horizontal velocity, ``heading_deg`` the
      circular mean of yaw, both true north, clockwise, [0, 360).
    * ``impact_t``: the stated impact when given, else the detected one (`Events.impact`, the
      onset of the landing's rise of ``|f|``); ``impact_speed_m_s`` ``|v|``, ``impact_vd_m_s``,
      ``impact_horizontal_speed_m_s``, ``impact_roll_deg``/``pitch_deg``/``yaw_deg`` and
      ``impact_swing_deg`` (the suspension axis' tilt) of the trajectory interpolated there.

    Args:
        traj: the solution trajectory (contract columns), ``t`` relative to the drop epoch.
        imu: the IMU record as `Imu` increments, or the `Drop` (its table, either kind).
        events: the detected events (relative times).
        exit_t, impact_t: stated times (relative), overriding the detected ones.
        epoch: s, added to every reported time (``drop.epoch`` gives the files' clock).
        cutoff_hz: the opening filter's cutoff, Hz.

    Returns:
        A JSON-able dict with the keys above (None where the data do not allow the number),
        plus ``"filter"`` describing the opening filter.
    """
    t_imu, f_b = _imu_specific_force(imu)
    exit_t = events.exit if exit_t is None else exit_t
    impact_t = events.impact if impact_t is None else impact_t
    keys = (
        "exit_t opening_shock_t opening_peak_g opening_onset_t inflated_t inflation_time_s "
        "steady_descent_start_t steady_descent_end_t steady_descent_start_h_m "
        "steady_descent_start_agl_m steady_descent_rate_m_s steady_descent_rate_sd_m_s "
        "steady_descent_rate_sea_level_m_s air_density_kg_m3 oscillation_amplitude_deg "
        "oscillation_max_deg glide_ratio ground_track_deg heading_deg impact_t impact_speed_m_s "
        "impact_vd_m_s impact_horizontal_speed_m_s impact_roll_deg impact_pitch_deg "
        "impact_yaw_deg impact_swing_deg"
    ).split()
    out: dict = dict.fromkeys(keys)
    out["filter"] = (
        f"|f_b| after a 4th-order Butterworth low-pass at {cutoff_hz:g} Hz per axis, "
        "zero phase (forward-backward)"
    )
    out["exit_t"] = exit_t
    opening = opening_from_record(t_imu, f_b, exit_t, cutoff_hz) if exit_t is not None else None
    if opening is not None:
        out.update(opening)
    t = traj["t"].to_numpy(dtype=np.float64)
    span = None
    if opening is not None and impact_t is not None:
        t_from = opening["inflated_t"] or opening["opening_shock_t"]
        span = steady_descent(t, traj["vd"].to_numpy(dtype=np.float64), t_from, impact_t)
    u_b = None
    if span is not None:
        sel = (t >= span[0]) & (t <= span[1])
        seg = traj.loc[sel]
        vd, h = seg["vd"].to_numpy(), seg["h_m"].to_numpy()
        rho = isa_density(h)
        vh_n = seg[["vn", "ve"]].to_numpy().mean(axis=0)
        speed_h = float(np.mean(np.hypot(seg["vn"].to_numpy(), seg["ve"].to_numpy())))
        out.update(
            steady_descent_start_t=span[0],
            steady_descent_end_t=span[1],
            steady_descent_start_h_m=_at(traj, span[0], "h_m"),
            steady_descent_start_agl_m=-_at(traj, span[0], "d"),
            steady_descent_rate_m_s=float(np.mean(vd)),
            steady_descent_rate_sd_m_s=float(np.std(vd)),
            steady_descent_rate_sea_level_m_s=float(np.mean(vd * np.sqrt(rho / RHO0_KG_M3))),
            air_density_kg_m3=float(np.mean(rho)),
            glide_ratio=speed_h / float(np.mean(vd)) if np.mean(vd) > 0 else None,
            ground_track_deg=float(np.degrees(np.arctan2(vh_n[1], vh_n[0])) % 360.0),
            heading_deg=_circular_mean_deg(seg["yaw_deg"].to_numpy()),
        )
        sel_imu = (t_imu >= span[0]) & (t_imu <= span[1])
        # Under canopy the riser tension dominates f_b, so its mean points up the risers.
        u_b = np.mean(f_b[sel_imu], axis=0) if sel_imu.any() else None
        if u_b is not None and np.linalg.norm(u_b) > 0:
            swing = swing_angle_deg(seg, u_b)
            out["oscillation_amplitude_deg"] = float(np.percentile(swing, 95.0))
            out["oscillation_max_deg"] = float(np.max(swing))
    if impact_t is not None and t[0] <= impact_t <= t[-1]:
        v = [_at(traj, impact_t, c) for c in ("vn", "ve", "vd")]
        out.update(
            impact_t=impact_t,
            impact_speed_m_s=float(np.linalg.norm(v)),
            impact_vd_m_s=v[2],
            impact_horizontal_speed_m_s=float(math.hypot(v[0], v[1])),
            impact_roll_deg=_angle_at(traj, impact_t, "roll_deg", 180.0),
            impact_pitch_deg=_at(traj, impact_t, "pitch_deg"),
            impact_yaw_deg=_angle_at(traj, impact_t, "yaw_deg", 360.0),
        )
        if u_b is not None:
            k = int(np.clip(np.searchsorted(t, impact_t), 0, t.size - 1))
            out["impact_swing_deg"] = float(swing_angle_deg(traj.iloc[[k]], u_b)[0])
    for k in TIME_KEYS:
        if out[k] is not None:
            out[k] = float(out[k]) + epoch
    return out
