"""The aircraft antenna's position at first motion from the whole run-in: the 1553 bus and the
payload receiver's re-broadcast fixes blended (issue 13, "a start from the whole aircraft
phase").

Before exit the payload's receiver tracks the aircraft's re-broadcast signal, so every fix of the
run-in is a fix of the aircraft's GPS antenna, the same point the 1553 bus reports. Their
difference at the fix times::

    d_i = gps_i - bus(t_i) = e_gps,i - e_bus(t_i)

removes the aircraft's motion entirely. The bus error of an aircraft navigator (a GPS/INS blend)
wanders over minutes; the receiver's error is white noise plus a slowly varying part. A straight
line fitted to ``d`` over the run-in and read at ``t`` (not the plain mean: the bus error drifts
within the window, ~0.5 m over a minute for a 1.5 m error correlated over 5 min, and a mean
would carry the window's average bus error, not the one at ``t``) measures
``e_gps(t) - e_bus(t)``, so the antenna position at ``t`` from the receiver alone is
``bus(t) + d_fit(t)``, good to the receiver's correlated error (the fit removes only its white
part). Blending that with the bus's own position (weights by
the two variances) gives the antenna to the better of the two, usually the receiver's
correlated level, where one interpolated bus sample is good only to the bus's metres.

What the data say and what is assumed:

* the white level per axis is *measured*: half the variance of the first differences of ``d``
  (consecutive fixes 0.1-1 s apart: the slowly varying errors of both sources cancel);
* the receiver's stated per-fix sigma (``pos_sigma_m``, one number, the RMS over the axes) is
  split over the axes in the measured white shape (horizontal and vertical errors are range
  errors mapped through the same satellite geometry), and its part above the white level is the
  correlated error, which the average does *not* reduce (no correlation time is assumed: the
  run-in may be shorter than it); at least half the white level is kept as correlated
  (multipath and atmosphere never average out entirely);
* the bus position sigma is the aircraft IC's stated figure (``bus_position_sigma_m``).

The antenna-to-load-station offset is not observable this way (both sources see the antenna);
its prior sigma stays in the initial condition's position sigma.
"""

from typing import NamedTuple

import numpy as np

import pdpas_jax as pj


class RunInAntenna(NamedTuple):
    """The blended aircraft-antenna correction at one time (see :func:`runin_antenna`)."""

    correction_n: np.ndarray  # (3,) m, NED: add to the bus antenna position at t
    sigma_n: np.ndarray  # (3,) m, NED: 1-sigma of the blended antenna position
    gps_sigma_n: np.ndarray  # (3,) m: 1-sigma of the receiver-only (averaged) antenna position
    white_m: np.ndarray  # (3,) m: measured white level of the fixes per axis
    correlated_m: np.ndarray  # (3,) m: the stated sigma's part above it (not averaged)
    fixes: int  # fixes averaged
    span_s: float  # s, first to last fix used


def _bus_position_at(drop: pj.Drop, t: np.ndarray) -> np.ndarray:
    bus = drop.bus1553
    tb = bus["t"].to_numpy(np.float64)
    return np.stack(
        [np.interp(t, tb, bus[c].to_numpy(np.float64)) for c in ("lat_deg", "lon_deg", "h_m")], -1
    )


def runin_antenna(
    drop: pj.Drop,
    t: float,
    *,
    window_s: float = 60.0,
    bus_position_sigma_m=(2.0, 2.0, 3.0),
    min_fixes: int = 20,
    gate_sigmas: float = 5.0,
) -> RunInAntenna | None:
    """Blend the re-broadcast fixes of the ``window_s`` before ``t`` with the 1553 bus
    (module docstring: a line fitted to fix minus bus, read at ``t``).

    Args:
        drop: with ``bus1553`` and ``gps`` tables (fixes before exit: the aircraft antenna).
        t: s, relative to the drop epoch, no later than first motion (the fixes used end there).
        window_s: s of run-in averaged before ``t``.
        bus_position_sigma_m: (3,) m, NED 1-sigma of the bus antenna position.
        min_fixes: fewer usable fixes give None (the bus alone is used).
        gate_sigmas: a receiver-minus-bus offset beyond this many sigmas of the two sources'
            stated errors (on any axis) means they disagree (a datum, a shifted receiver, a
            wrong bus word): None, the bus alone is used, rather than a start pulled to either.

    Returns:
        :class:`RunInAntenna`, or None without enough fixes inside the bus record or when the
        two sources disagree.
    """
    bus, gps = drop.bus1553, drop.gps
    if bus is None or not len(bus) or gps is None or not len(gps):
        return None
    tb = bus["t"].to_numpy(np.float64)
    tg = gps["t"].to_numpy(np.float64)
    t_end = min(float(t), float(drop.settings.first_motion))
    sel = (tg >= max(t_end - window_s, tb[0])) & (tg <= min(t_end, tb[-1]))
    if sel.sum() < min_fixes:
        return None
    tg = tg[sel]
    llh_g = gps.loc[sel, ["lat_deg", "lon_deg", "h_m"]].to_numpy(np.float64)
    llh_b = _bus_position_at(drop, tg)
    lat = np.deg2rad(llh_b[:, 0])
    R_M, R_N = (np.asarray(r) for r in pj.radii(lat))
    dlon = (llh_g[:, 1] - llh_b[:, 1] + 180.0) % 360.0 - 180.0
    d = np.stack(
        [
            np.deg2rad(llh_g[:, 0] - llh_b[:, 0]) * (R_M + llh_b[:, 2]),
            np.deg2rad(dlon) * (R_N + llh_b[:, 2]) * np.cos(lat),
            -(llh_g[:, 2] - llh_b[:, 2]),
        ],
        -1,
    )
    # Outliers (a multipath jump, a bad bus word): 5 robust sigmas from the median.
    med = np.median(d, axis=0)
    mad = 1.4826 * np.median(np.abs(d - med), axis=0)
    ok = np.all(np.abs(d - med) <= 5.0 * np.maximum(mad, 1e-3), axis=1)
    d, tg = d[ok], tg[ok]
    if d.shape[0] < min_fixes:
        return None
    dt = np.diff(tg)
    close = (dt > 0.0) & (dt <= 1.0)
    if close.sum() < min_fixes // 2:
        return None
    white2 = 0.5 * np.var(np.diff(d, axis=0)[close], axis=0)
    white2 = np.maximum(white2, 1e-6)
    if "pos_sigma_m" in gps:
        stated = float(np.median(gps.loc[sel, "pos_sigma_m"].to_numpy(np.float64)))
    else:
        stated = float(pj.DEFAULT_POS_SIGMA_M)
    stated2_axis = stated**2 * 3.0 * white2 / white2.sum()
    corr2 = np.maximum(stated2_axis - white2, 0.25 * white2)
    n = d.shape[0]
    X = np.stack([np.ones(n), tg - t_end], -1)
    coef, *_ = np.linalg.lstsq(X, d, rcond=None)
    var_intercept = float(np.linalg.inv(X.T @ X)[0, 0])  # per unit white variance
    gps2 = white2 * var_intercept + corr2
    bus2 = np.asarray(bus_position_sigma_m, np.float64) ** 2
    if np.any(np.abs(coef[0]) > gate_sigmas * np.sqrt(bus2 + gps2)):
        return None
    k = bus2 / (bus2 + gps2)
    return RunInAntenna(
        correction_n=k * coef[0],
        sigma_n=np.sqrt(bus2 * gps2 / (bus2 + gps2)),
        gps_sigma_n=np.sqrt(gps2),
        white_m=np.sqrt(white2),
        correlated_m=np.sqrt(corr2),
        fixes=int(n),
        span_s=float(tg[-1] - tg[0]),
    )
