"""Error analysis of a trajectory solution against truth or KTM data, per phase of the drop.

The PDPAS paper (Tiaden and Yakimenko 2008, Section V.B, Figures 21-23) judges a solution by its
position, velocity and attitude errors against a truth source (differential GPS, KTM), and finds
that the span between aircraft exit and GPS acquisition, where the INS runs on the IMU alone, holds
almost all of the error. So statistics are given per phase:

=============  ==================================  ==========================================
phase          span                                why
=============  ==================================  ==========================================
aircraft       ``[first_motion, exit)``            initial conditions from aircraft data
exit_to_gps    ``[exit, gps_acquired)``            IMU only: the span that matters
canopy_gps     ``[gps_acquired, impact]``          GPS blended
whole_drop     ``[first_motion, impact]``          everything
=============  ==================================  ==========================================

Errors are ``solution - reference``: the solution is interpolated linearly to the reference times
(angles unwrapped first), never extrapolated. Quantities (keys of `QUANTITIES`) carry their unit in
their name; for each, per phase, ``rms``, ``p95`` (95th percentile of the absolute value), ``max``
(of the absolute value), ``mean`` (signed, the bias) and ``n`` (finite samples). A phase with no
sample gives ``None`` statistics, so the result stays valid JSON.

Where the solution carries ``sigma_*`` columns, ``consistency`` gives per phase and axis the
fraction of samples whose error lies within two reported sigmas; for an honest Gaussian
uncertainty it is near 0.954 (`TWO_SIGMA_GAUSSIAN`), much lower means overconfidence.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from .._core.earth import geodetic_to_ned

__all__ = [
    "PHASES",
    "QUANTITIES",
    "SIGMA_COLUMNS",
    "TWO_SIGMA_GAUSSIAN",
    "phase_spans",
    "phase_mask",
    "error_analysis",
    "wrap_deg",
]

#: Phase names in display order, with a human label.
PHASES: dict[str, str] = {
    "aircraft": "In the aircraft (first motion to exit)",
    "exit_to_gps": "Exit to GPS acquisition (IMU only)",
    "canopy_gps": "Under canopy with GPS (acquisition to impact)",
    "whole_drop": "Whole drop (first motion to impact)",
}

#: Error quantities: key -> (label, unit). Position and attitude where the reference has them,
#: velocity for truth references only.
QUANTITIES: dict[str, tuple[str, str]] = {
    "pos_horiz_m": ("horizontal position", "m"),
    "pos_vert_m": ("vertical position (d)", "m"),
    "pos_n_m": ("north position", "m"),
    "pos_e_m": ("east position", "m"),
    "pos_d_m": ("down position", "m"),
    "vel_norm_m_s": ("velocity (norm)", "m/s"),
    "vel_n_m_s": ("north velocity", "m/s"),
    "vel_e_m_s": ("east velocity", "m/s"),
    "vel_d_m_s": ("down velocity", "m/s"),
    "att_deg": ("attitude (total angle)", "deg"),
    "roll_deg": ("roll", "deg"),
    "pitch_deg": ("pitch", "deg"),
    "yaw_deg": ("yaw", "deg"),
}

#: Error-series column -> the solution's sigma column for it (the contract's names).
SIGMA_COLUMNS: dict[str, str] = {
    "pos_n_m": "sigma_n",
    "pos_e_m": "sigma_e",
    "pos_d_m": "sigma_d",
    "vel_n_m_s": "sigma_vn",
    "vel_e_m_s": "sigma_ve",
    "vel_d_m_s": "sigma_vd",
    "roll_deg": "sigma_roll_deg",
    "pitch_deg": "sigma_pitch_deg",
    "yaw_deg": "sigma_yaw_deg",
}

#: P(|x| <= 2 sigma) for a Gaussian.
TWO_SIGMA_GAUSSIAN = math.erf(2.0 / math.sqrt(2.0))

_EULER = ("roll_deg", "pitch_deg", "yaw_deg")
# Phases that end at impact (or the end of data) include their end sample; the others are
# half-open so that a sample on a boundary belongs to exactly one sub-phase.
_CLOSED_PHASES = ("canopy_gps", "whole_drop")


def _num(x: Any) -> float | None:
    """A finite float, or None for a missing or non-finite value."""
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def phase_spans(events: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """The drop's analysis phases from its events.

    Args:
        events: ``first_motion``, ``exit``, ``gps_acquired``, ``impact``, ``end``: s on the drop's
            relative clock; any may be missing, None or NaN.

    Returns:
        ``{phase: (start, end)}`` in `PHASES` order for the phases whose bounds are known and
        increasing: ``aircraft`` (first_motion..exit), ``exit_to_gps`` (exit..gps_acquired),
        ``canopy_gps`` (gps_acquired..impact) and ``whole_drop`` (first_motion..impact). Where no
        impact was detected, ``end`` (the end of data) closes the last two instead.
    """
    fm, ex, gps = (_num(events.get(k)) for k in ("first_motion", "exit", "gps_acquired"))
    last = _num(events.get("impact"))
    if last is None:
        last = _num(events.get("end"))
    bounds = {
        "aircraft": (fm, ex),
        "exit_to_gps": (ex, gps),
        "canopy_gps": (gps, last),
        "whole_drop": (fm, last),
    }
    return {k: (a, b) for k, (a, b) in bounds.items() if a is not None and b is not None and b > a}


def phase_mask(t: np.ndarray, phase: str, span: tuple[float, float]) -> np.ndarray:
    """Boolean mask of the times ``t`` (s) inside ``span`` for ``phase`` (see module docstring)."""
    a, b = span
    t = np.asarray(t, dtype=np.float64)
    return (t >= a) & ((t <= b) if phase in _CLOSED_PHASES else (t < b))


def wrap_deg(x: np.ndarray) -> np.ndarray:
    """Angles (deg) wrapped to [-180, 180)."""
    return (np.asarray(x, dtype=np.float64) + 180.0) % 360.0 - 180.0


def _interp(t_ref: np.ndarray, t: np.ndarray, y: np.ndarray, angle: bool = False) -> np.ndarray:
    """Linear interpolation of ``y(t)`` at ``t_ref``; NaN outside ``[t[0], t[-1]]``.

    Angles (deg) are unwrapped first so that a crossing of +-180 between two samples interpolates
    through the short way; NaN samples are dropped (np.unwrap and np.interp need finite data).
    """
    y = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(y) & np.isfinite(t)
    if ok.sum() < 2:
        return np.full(t_ref.shape, np.nan)
    tt, yy = t[ok], y[ok]
    if angle:
        yy = np.unwrap(yy, period=360.0)
    out = np.interp(t_ref, tt, yy)
    out[(t_ref < tt[0]) | (t_ref > tt[-1])] = np.nan
    return out


def _ned(df: pd.DataFrame, origin: tuple[float, float, float] | None) -> np.ndarray | None:
    """(N, 3) tangent-plane position from ``n, e, d`` or, failing that, from lat/lon/h."""
    if all(c in df.columns for c in ("n", "e", "d")):
        return df[["n", "e", "d"]].to_numpy(dtype=np.float64)
    if origin is not None and all(c in df.columns for c in ("lat_deg", "lon_deg", "h_m")):
        lat0, lon0, h0 = (float(x) for x in origin)
        r = geodetic_to_ned(
            np.deg2rad(df["lat_deg"].to_numpy(dtype=np.float64)),
            np.deg2rad(df["lon_deg"].to_numpy(dtype=np.float64)),
            df["h_m"].to_numpy(dtype=np.float64),
            (math.radians(lat0), math.radians(lon0), h0),
        )
        return np.asarray(r, dtype=np.float64)
    return None


def _dcm_from_rpy_deg(rpy_deg: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw (deg) -> (N, 3, 3) ``C_nb = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = np.deg2rad(rpy_deg).T
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty((r.shape[0], 3, 3))  # filled in place: no stack of stacks
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
    )
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = (
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
    )
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = -sp, cp * sr, cp * cr
    return out


def _attitude_angle_deg(rpy_sol: np.ndarray, rpy_ref: np.ndarray) -> np.ndarray:
    """Angle (deg) of the rotation between two attitudes, free of the Euler singularity.

    ``atan2(|vee(E - E^T)| / 2, (tr E - 1) / 2)`` with ``E = C_ref^T C_sol``: accurate at small
    angles, where ``arccos`` of the trace loses half the digits. The entries of ``E`` it needs
    are summed column by column over the N samples (the sums of ``einsum``, in its order).
    """
    R, S = _dcm_from_rpy_deg(rpy_ref), _dcm_from_rpy_deg(rpy_sol)

    def e(i: int, k: int) -> np.ndarray:  # E[:, i, k] = sum_j R[:, j, i] S[:, j, k]
        return R[:, 0, i] * S[:, 0, k] + R[:, 1, i] * S[:, 1, k] + R[:, 2, i] * S[:, 2, k]

    v0, v1, v2 = e(2, 1) - e(1, 2), e(0, 2) - e(2, 0), e(1, 0) - e(0, 1)
    s = 0.5 * np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    c = 0.5 * ((e(0, 0) + e(1, 1) + e(2, 2)) - 1.0)
    return np.rad2deg(np.arctan2(s, c))


def _stats(x: np.ndarray) -> dict[str, float | int | None]:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"rms": None, "p95": None, "max": None, "mean": None, "n": 0}
    a = np.abs(x)
    return {
        "rms": float(np.sqrt(np.mean(x * x))),
        "p95": float(np.percentile(a, 95.0)),
        "max": float(a.max()),
        "mean": float(x.mean()),
        "n": int(x.size),
    }


def error_analysis(
    solution: pd.DataFrame,
    reference: pd.DataFrame,
    kind: str,
    origin: tuple[float, float, float] | None,
    events: Mapping[str, Any],
) -> dict[str, Any]:
    """Errors of a solution against a truth or KTM reference, as time series and per phase.

    Args:
        solution: the contract's trajectory columns (``t`` s relative, ``n, e, d`` m tangent plane
            or ``lat_deg, lon_deg, h_m``, ``vn, ve, vd`` m/s NED, ``roll_deg, pitch_deg,
            yaw_deg``), optionally ``sigma_*``; rows in increasing ``t``.
        reference: ``kind="truth"``: the truth table (``t, n, e, d, vn, ve, vd``, Euler angles,
            lat/lon/h); ``kind="ktm"``: ``t, n, e, d`` and optionally Euler angles.
        kind: ``"truth"`` or ``"ktm"`` (velocity errors for truth only: KTM gives position).
        origin: ``(lat_deg, lon_deg, h_m)`` of the tangent plane, used where a table gives
            geodetic position only.
        events: as for `phase_spans`.

    Returns:
        JSON-friendly ``{"kind", "n_reference", "t_range", "spans": {phase: [a, b]},
        "phases": {phase: {quantity: {"rms", "p95", "max", "mean", "n"}}},
        "consistency": {phase: {quantity: {"within_2sigma", "n"}}}}`` (``consistency`` empty
        without sigma columns) plus ``"series"``: a DataFrame with ``t``, the signed error of each
        quantity in `QUANTITIES` that could be formed, and the solution's sigmas at those times
        (not JSON: drop it before writing).

    Raises:
        ValueError: for an unknown ``kind`` or tables lacking ``t`` or any position.
    """
    if kind not in ("truth", "ktm"):
        raise ValueError(f"kind must be 'truth' or 'ktm', got {kind!r}")
    for name, df in (("solution", solution), ("reference", reference)):
        if "t" not in df.columns:
            raise ValueError(f"{name} table has no 't' column")
    t_sol = solution["t"].to_numpy(dtype=np.float64)
    t_ref_all = reference["t"].to_numpy(dtype=np.float64)
    # Compare only where the solution exists: no extrapolation.
    keep = np.isfinite(t_ref_all)
    if t_sol.size:
        keep &= (t_ref_all >= np.nanmin(t_sol)) & (t_ref_all <= np.nanmax(t_sol))
    else:
        keep &= False
    ref = reference.loc[keep].reset_index(drop=True)
    t = ref["t"].to_numpy(dtype=np.float64)

    series: dict[str, np.ndarray] = {"t": t}
    r_sol, r_ref = _ned(solution, origin), _ned(ref, origin)
    if r_sol is None or r_ref is None:
        raise ValueError("solution and reference need n, e, d (or lat_deg, lon_deg, h_m) columns")
    dr = np.stack([_interp(t, t_sol, r_sol[:, i]) for i in range(3)], -1) - r_ref
    series["pos_n_m"], series["pos_e_m"], series["pos_d_m"] = dr.T
    series["pos_horiz_m"] = np.hypot(dr[:, 0], dr[:, 1])
    series["pos_vert_m"] = dr[:, 2]

    vel = ("vn", "ve", "vd")
    if kind == "truth" and all(c in ref.columns and c in solution.columns for c in vel):
        v_sol = np.stack([_interp(t, t_sol, solution[c].to_numpy()) for c in vel], -1)
        dv = v_sol - ref[list(vel)].to_numpy(dtype=np.float64)
        series["vel_n_m_s"], series["vel_e_m_s"], series["vel_d_m_s"] = dv.T
        series["vel_norm_m_s"] = np.linalg.norm(dv, axis=-1)

    have_att = [c for c in _EULER if c in ref.columns and c in solution.columns]
    rpy_sol = {c: _interp(t, t_sol, solution[c].to_numpy(), angle=True) for c in have_att}
    for c in have_att:
        series[c] = wrap_deg(rpy_sol[c] - ref[c].to_numpy(dtype=np.float64))
    if len(have_att) == 3:
        sol3 = np.stack([rpy_sol[c] for c in _EULER], -1)
        series["att_deg"] = _attitude_angle_deg(sol3, ref[list(_EULER)].to_numpy(np.float64))

    sig_cols = {q: s for q, s in SIGMA_COLUMNS.items() if q in series and s in solution.columns}
    for s in sig_cols.values():
        series[s] = _interp(t, t_sol, solution[s].to_numpy())

    spans = phase_spans(events)
    phases: dict[str, dict[str, Any]] = {}
    consistency: dict[str, dict[str, Any]] = {}
    for phase, span in spans.items():
        m = phase_mask(t, phase, span)
        phases[phase] = {q: _stats(series[q][m]) for q in QUANTITIES if q in series}
        if sig_cols:
            consistency[phase] = {}
            for q, s in sig_cols.items():
                e, sg = series[q][m], series[s][m]
                ok = np.isfinite(e) & np.isfinite(sg)
                n = int(ok.sum())
                frac = float(np.mean(np.abs(e[ok]) <= 2.0 * sg[ok])) if n else None
                consistency[phase][q] = {"within_2sigma": frac, "n": n}

    order = ["t"] + [q for q in QUANTITIES if q in series] + list(sig_cols.values())
    return {
        "kind": kind,
        "n_reference": int(t.size),
        "t_range": [float(t[0]), float(t[-1])] if t.size else None,
        "spans": {k: [float(a), float(b)] for k, (a, b) in spans.items()},
        "phases": phases,
        "consistency": consistency,
        "series": pd.DataFrame({k: series[k] for k in order}),
    }
