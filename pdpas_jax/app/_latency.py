"""The latency of a flight log's GPS fixes, estimated from the record itself.

Why. An autopilot logs a fix when its driver has parsed the receiver's message, not when the
receiver measured it: the stamp lags the measurement by the receiver's solution and transport
latency, ~0.1-0.25 s for the u-blox receivers of PX4 and ArduPilot vehicles (their own EKFs
take it as a parameter, ``EKF2_GPS_DELAY`` 110 ms and ``GPS_DELAY_MS`` 220 ms by default). The
IMU is stamped when sampled. Fused at its stamp, a fix then reports the state of ``tau`` seconds
earlier: in a turn or an acceleration ``a``, a velocity error ``a tau`` (0.25 m/s at 1 m/s^2 and
0.25 s, several of a receiver's 0.1 m/s sigma), and a position error ``v tau``. The filter's gate
rejects such fixes and the rest pull the solution off. Both public flight logs this was checked
on show it: smoothed velocity against the fixes, the fixes read ``tau`` later (horizontal RMS,
m/s), PX4 log 376 0.100 at 0 s, 0.082 at 0.10 s; an ArduCopter 3.1 log of 2014, 0.303 at 0 s,
0.239 at 0.25 s, 39 % of its velocity fixes rejected by the gate.

The estimate. A fix stamped ``t_k`` measured the state at ``t_k - tau``. The IMU alone knows how
the velocity changed between two instants, to millimetres per second over a second: with the
smoothed attitude ``C_nb`` and accelerometer bias ``b_a``, the IMU velocity curve ``V(t) = sum_j
(C_nb(t_{j-1}) (dv_b,j - b_a dt_j) + g_n dt_j)`` (Coriolis and transport terms, ~1e-3 m/s^2,
left out). The fixes' velocity changes over a baseline of about a second (`BASELINE_S`, ``m``
fixes) must match its changes over the same span read ``tau`` earlier::

    RSS(tau) = sum_k |(v_gps,k+m - v_gps,k) - (V(t_k+m - tau) - V(t_k - tau))|^2 / sigma_v,k^2

(horizontal components; the vertical carries the gravity model's and the vertical bias's slow
errors, which a difference over a second keeps but a turn does not excite), less the running
mean of the residuals over `HIGH_PASS_S`: an accelerometer bias or a tilt error of the solution
makes a slowly varying residual (``b B`` over a baseline ``B``), and a solution fitted to lagged
fixes has such errors (on NaveGo's set with a 0.25 s lag its smoothed accelerometer bias was off
by about 1 m/s^2, which drowned the lag). Its sensitivity to ``tau`` is the change of
acceleration across the baseline, so turns and accelerations decide it. Unlike the smoothed
velocity, ``V`` is not pulled towards the lagged fixes (measured on NaveGo's set with a 0.25 s
lag put on its stamps: the smoothed velocity's minimum was at 0.04 s, then 0.03 s more per
pass). It is searched on a grid (`LAG_GRID_S`, 10 ms) and refined by the parabola through the
smallest value and its neighbours; the fixes are moved by it (``t_k - tau``), the filter and
smoother run again, and the remaining latency (against the new attitude and bias) is estimated
and added, until it is below `CONVERGED_S` or after `MAX_PASSES` passes.

Significance. A latency is applied only where it explains the residuals beyond their noise:
``RSS(0) - RSS(tau) > chi2_1(99.9 %) * RSS(tau) / n_eff``, a likelihood-ratio test of the one
parameter, with ``n_eff`` the residuals counted once per baseline (the differences overlap, and
a receiver's velocity errors are correlated over about a second). A record without manoeuvres,
or whose fixes are stamped at measurement, gives no significant latency and keeps its fixes as
they are. A minimum at the edge of the grid is not trusted either (reported, not applied).

Velocity only: the receiver's position error is correlated over minutes and would mix its
slow wander into the fit. The antenna's lever-arm velocity is left out (imported flights have
none stated), as are the scale factors and misalignments of a 27-state solution (parts in a
thousand of the velocity change). Applied to ``kind = "flight"`` records, whose fixes come from
a log; a drop's fixes carry the contract's measurement times.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from .._core.strapdown_parallel import _qrotate  # component-wise: NumPy arrays stay on the host

__all__ = ["LAG_GRID_S", "correct_latency", "estimate_latency", "imu_velocity", "latency_residuals"]

#: Latencies searched, s: negative ones too (a fix stamped early), to see a clear minimum.
LAG_GRID_S = np.round(np.arange(-0.2, 0.6001, 0.01), 10)
CONVERGED_S = 0.005  # s: the remaining latency below which the passes stop
MAX_PASSES = 3  # filter and smoother passes with moved fixes at most
CHI2_1_999 = 10.828  # chi-square of one degree of freedom, 99.9 %
BASELINE_S = 1.0  # s: the span of the velocity changes compared
HIGH_PASS_S = 10.0  # s: the residuals' running mean over this span is removed
G_N = 9.80619920  # m/s^2: normal gravity at 45 deg latitude (a constant: see imu_velocity)


def imu_velocity(t, q_nb, dv_b, accel_bias) -> np.ndarray:
    """``V`` of the module docstring: (N, 3) the IMU's velocity curve, NED, m/s, from 0 at the
    first sample (increments of sample k over ``(t_{k-1}, t_k]``, resolved with the attitude at
    ``t_{k-1}``; normal gravity at 45 deg, whose error is a constant slope that horizontal
    components do not see)."""
    t = np.asarray(t, np.float64)
    dt = np.diff(t, prepend=t[0])[:, None]
    dv = np.asarray(dv_b, np.float64) - np.asarray(accel_bias, np.float64) * dt
    q = np.asarray(q_nb, np.float64)
    inc = np.zeros_like(dv)
    inc[1:] = np.column_stack(_qrotate(tuple(q[:-1].T), tuple(dv[1:].T)))  # C_nb dv, on the host
    inc[:, 2] += G_N * dt[:, 0]
    return np.cumsum(inc, axis=0)


def latency_residuals(t, V, fix_t, fix_v, fix_sigma, lags, m: int) -> tuple[np.ndarray, int]:
    """``RSS(tau)`` for each of ``lags`` (module docstring) and the number of residual terms.

    Args:
        t: (N,) IMU times, s, increasing; V: (N, 3) :func:`imu_velocity` there.
        fix_t: (M,) fix stamps, s (non-finite: padding); fix_v: (M, 3) their velocities
            (non-finite rows: none); fix_sigma: (M,) or (M, 3) their 1-sigma, m/s.
        lags: (L,) latencies, s; m: the baseline in fixes.
    """
    t = np.asarray(t, np.float64)
    tf = np.asarray(fix_t, np.float64)
    vf = np.asarray(fix_v, np.float64)
    sig = np.broadcast_to(np.asarray(fix_sigma, np.float64).reshape(len(tf), -1), vf.shape)
    lags = np.asarray(lags, np.float64)
    ok = np.isfinite(tf) & np.all(np.isfinite(vf), axis=1) & np.all(sig > 0, axis=1)
    # only fixes whose every shifted time is inside the record: the same terms for every lag
    ok &= (tf - lags.max() >= t[0]) & (tf - lags.min() <= t[-1])
    tf, vf, sig = tf[ok], vf[ok, :2], sig[ok, :2]
    if len(tf) <= m:
        return np.zeros(len(lags)), 0
    a, b = slice(0, len(tf) - m), slice(m, len(tf))
    dv_gps = vf[b] - vf[a]
    var = sig[a] ** 2 + sig[b] ** 2
    w = max(3, round(HIGH_PASS_S * m / BASELINE_S))  # the high-pass window, in differences
    rss = np.empty(len(lags))
    for i, lag in enumerate(lags):
        Vq = np.column_stack([np.interp(tf - lag, t, V[:, j]) for j in range(2)])
        r = dv_gps - (Vq[b] - Vq[a])
        rss[i] = float(np.sum((r - _moving_mean(r, w)) ** 2 / var))
    return rss, int(dv_gps.size)


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    """The centred mean of ``x`` (K, ...) over ``w`` rows (fewer at the ends)."""
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    k = np.arange(len(x))
    lo, hi = np.maximum(k - w // 2, 0), np.minimum(k + w // 2 + 1, len(x))
    return (c[hi] - c[lo]) / (hi - lo).reshape((-1,) + (1,) * (x.ndim - 1))


def estimate_latency(t, V, fixes) -> tuple[float, dict]:
    """The latency of ``fixes`` (a GpsFixes) against the IMU velocity curve ``V`` at ``t``
    (:func:`imu_velocity`), and the test's numbers: ``(tau s, info)``; ``tau`` 0.0 where it is
    not significant (module docstring)."""
    tf = np.asarray(fixes.t, np.float64)
    fin = np.isfinite(tf)
    rate = (fin.sum() - 1) / max(float(np.ptp(tf[fin])), 1e-9) if fin.sum() > 1 else 1.0
    m = max(1, round(rate * BASELINE_S))
    rss, n = latency_residuals(t, V, tf, fixes.v_n, fixes.vel_sigma_m_s, LAG_GRID_S, m)
    if n == 0:
        return 0.0, {"significant": False, "why": "too few velocity fixes inside the record"}
    i = int(np.argmin(rss))
    tau = float(LAG_GRID_S[i])
    if 0 < i < len(rss) - 1:  # the parabola's vertex through the minimum and its neighbours
        y0, y1, y2 = rss[i - 1], rss[i], rss[i + 1]
        den = y0 - 2.0 * y1 + y2
        if den > 0:
            step = float(LAG_GRID_S[1] - LAG_GRID_S[0])
            tau += 0.5 * step * (y0 - y2) / den
    zero = int(np.argmin(np.abs(LAG_GRID_S)))
    n_eff = n / m
    gain = float(rss[zero] - rss[i])
    needed = CHI2_1_999 * float(rss[i]) / max(n_eff, 1.0)
    edge = i in (0, len(rss) - 1)
    info = {
        "estimate_s": tau,
        "baseline_fixes": m,
        "rss_at_0": float(rss[zero]),
        "rss_at_estimate": float(rss[i]),
        "residual_terms": n,
        "independent_terms": n_eff,
        "rss_gain": gain,
        "rss_gain_needed": needed,
        "at_grid_edge": edge,
        "significant": bool(gain > needed and not edge),
    }
    return (tau if info["significant"] else 0.0), info


def shift_fixes(fixes, lag: float):
    """``fixes`` read ``lag`` s earlier (their measurement times); padding stays padding."""
    t = np.asarray(fixes.t, np.float64) - lag
    return fixes._replace(t=jnp.asarray(t))


def correct_latency(
    first, fixes, run_again: Callable, imu, stated: float | None = None
) -> tuple[tuple, object, dict]:
    """The fixes moved to their measurement times and the passes run on them.

    Args:
        first: ``(forward, smooth)`` of a pass on ``fixes`` as stamped.
        fixes: the GpsFixes of that pass.
        run_again: ``run_again(fixes) -> (forward, smooth)``, one filter and smoother pass.
        imu: the pass's Imu (increments), sample for sample with the smoothed solution.
        stated: a latency the user states (s; ``pdpas process --gps-latency``): the fixes are
            moved by it and nothing is estimated; 0 keeps them as stamped. None: estimated.

    Returns:
        ``((forward, smooth), fixes, info)``: the last pass and its fixes (``first`` and
        ``fixes`` unchanged where no latency is significant), and what was estimated per pass.
    """
    if stated is not None:
        info = {"latency_s": float(stated), "applied": stated != 0.0, "source": "stated"}
        if stated == 0.0:
            return first, fixes, info
        moved = shift_fixes(fixes, float(stated))
        return run_again(moved), moved, info
    out, total, passes = first, 0.0, []
    for _ in range(MAX_PASSES):
        smooth = out[1]
        t = np.asarray(smooth.nav.t, np.float64)
        k = int(np.argmax(t)) + 1  # the samples up to the last one (padding repeats it)
        V = imu_velocity(t[:k], np.asarray(smooth.nav.q_nb)[:k], np.asarray(imu.dv_b)[:k],
                         np.asarray(smooth.accel_bias)[:k])  # fmt: skip
        tau, info = estimate_latency(t[:k], V, shift_fixes(fixes, total))
        passes.append(info)
        if tau == 0.0:
            break
        total += tau
        out = run_again(shift_fixes(fixes, total))
        if abs(tau) < CONVERGED_S:
            break
    total = float(total)
    applied = bool(total != 0.0)
    info = {
        "latency_s": total,
        "applied": applied,
        "source": "the fixes' velocity changes against the IMU's read earlier (_latency)",
        "passes": passes,
    }
    if applied:
        return out, shift_fixes(fixes, total), info
    return first, fixes, info
