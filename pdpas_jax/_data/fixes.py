"""A drop's measurements as the estimators take them: GPS fixes, IMU increments, the origin.

The one place a drop's ``gps.csv``, IMU table and ``[origin]`` become the filter's and the fits'
inputs (:class:`pdpas_jax.GpsFixes`, :class:`pdpas_jax.Imu`, the tangent-plane origin), used
by the pipeline, the real-time estimator, the campaign and every calibration fit.

Default GPS sigmas, used only where ``gps.csv`` has no ``pos_sigma_m`` / ``vel_sigma_m_s``
column: 3 m per position axis and 0.1 m/s per velocity axis, a standalone (no SBAS, no RTK)
receiver's 1-sigma under a canopy: ~2.5 m CEP horizontally with the vertical worse, and a
Doppler velocity of 0.05-0.1 m/s degraded by the swinging antenna. Optimistic sigmas are the
costlier mistake (the filter's chi-square gate then rejects good fixes), so the defaults err
high; a receiver that reports its own sigmas overrides them row by row.
"""

import jax
import numpy as np

from .._core.imu import imu_from_rates
from .._core.state import Imu
from .._estimation.gps import DEFAULT_POS_SIGMA_M, DEFAULT_VEL_SIGMA_M_S, GpsFixes, pad_fixes
from .drop import Drop

__all__ = [
    "DEFAULT_POS_SIGMA_M",  # m, per axis, where gps.csv has no pos_sigma_m
    "DEFAULT_VEL_SIGMA_M_S",  # m/s, per axis, where gps.csv has no vel_sigma_m_s
    "fixes_from_drop",
    "imu_from_drop",
    "origin_of",
]


def _span(t: np.ndarray, t_start, t_end, open_start: bool) -> np.ndarray:
    lo = -np.inf if t_start is None else float(t_start)
    hi = np.inf if t_end is None else float(t_end)
    return ((t > lo) if open_start else (t >= lo)) & (t <= hi)


def fixes_from_drop(
    drop: Drop,
    t_start: float | None = None,
    t_end: float | None = None,
    *,
    after: bool = False,
    size: int | None = None,
    bucket: int | None = None,
) -> GpsFixes:
    """The receiver's fixes of a drop in ``[t_start, t_end]`` (``(t_start, t_end]`` with
    ``after``), padded with ``t = nan``.

    The ``pos_sigma_m`` and ``vel_sigma_m_s`` columns are used where present, else
    :data:`DEFAULT_POS_SIGMA_M` and :data:`DEFAULT_VEL_SIGMA_M_S` (see the module docstring).
    Before exit the receiver tracks the aircraft's re-broadcast antenna: start at or after
    exit to get the payload's own antenna.

    Args:
        drop: the drop.
        t_start, t_end: s, relative to the drop epoch (default: all fixes).
        after: exclude fixes at exactly ``t_start``.
        size: pad to exactly this many fixes.
        bucket: pad to the next multiple of this (shapes shared by many drops); ignored with
            ``size``.

    Returns:
        (M,) :class:`pdpas_jax.GpsFixes`, float64, sigmas (M, 3).

    Raises:
        ValueError: if ``size`` is smaller than the number of fixes.
    """
    g = drop.gps
    g = g.loc[_span(g["t"].to_numpy(np.float64), t_start, t_end, after)]
    n = len(g)

    def sigma(column, default):
        x = g[column].to_numpy(np.float64) if column in g else np.full(n, default)
        return np.repeat(x[:, None], 3, axis=1)

    fixes = GpsFixes(
        g["t"].to_numpy(np.float64),
        np.deg2rad(g["lat_deg"].to_numpy(np.float64)),
        np.deg2rad(g["lon_deg"].to_numpy(np.float64)),
        g["h_m"].to_numpy(np.float64),
        g[["vn", "ve", "vd"]].to_numpy(np.float64).reshape(n, 3),
        sigma("pos_sigma_m", DEFAULT_POS_SIGMA_M),
        sigma("vel_sigma_m_s", DEFAULT_VEL_SIGMA_M_S),
    )
    if size is None:
        size = n + ((-n) % bucket if bucket else 0)
    return pad_fixes(fixes, size)


def imu_from_drop(drop: Drop, t_start: float | None = None, t_end: float | None = None) -> Imu:
    """The drop's IMU samples in ``[t_start, t_end]`` as increments (float64; rates are
    converted by the trapezoidal rule, :func:`pdpas_jax.imu_from_rates`)."""
    t, w, f = drop.imu_arrays()
    sel = _span(np.asarray(t), t_start, t_end, False)
    # device_put, not jnp.asarray (a ``stage`` program per shape, compiled in every process)
    t, w, f = (jax.device_put(np.asarray(x, np.float64)[sel]) for x in (t, w, f))
    if drop.settings.imu_kind == "rates":
        return imu_from_rates(t, w, f)
    return Imu(t, w, f)


def origin_of(drop: Drop) -> tuple[float, float, float]:
    """``(lat0_rad, lon0_rad, h0_m)`` of the drop's tangent plane (``[origin]``)."""
    o = drop.settings.origin
    return (float(np.deg2rad(o.lat_deg)), float(np.deg2rad(o.lon_deg)), float(o.h_m))
