"""Logger dropouts in an IMU record: bridged with constant-rate samples, or refused.

Real autopilot logs (PX4, ArduPilot) lose IMU records when the logger falls behind: a few
samples here and there, and now and then whole seconds (``pdpas import px4`` keeps them as gaps
in ``t``; :func:`pdpas_jax.load_drop` accepts them with ``allow_gaps=True``). This module turns
such a record into one the estimator can run on:

* A gap of up to :data:`MAX_BRIDGE_GAP_S` (10 s) is **bridged**: samples at the nominal rate
  are inserted across it with constant-rate increments (below), and the rows are marked in a
  boolean ``gap`` column of the returned IMU table. Gaps closer together than
  :data:`MERGE_S` form one bridged span (PX4's dropouts come in bursts).
* A span of at most :data:`SMALL_GAP_SAMPLES` missing samples is **small**: filled the same
  way, reported in one summary line, and not marked (a few samples of constant rate are within
  the sensor's own noise over 40 ms; the estimator treats them as ordinary samples, as
  ``repair=True`` does today).
* A gap longer than 10 s raises :class:`DropError` naming the IMU file, column ``t`` and row:
  an INS coasting on a guessed rate for longer than that is not a solution.

How the increments across a gap are made (the contract: row ``k`` covers ``(t[k-1], t[k]]``):

* ``rates`` records: inserted rows carry the rates interpolated linearly between the mean
  rate before the gap and that after it.
* ``increments`` records that state each row's own integration interval (PX4's
  ``gyro_integral_dt``, imported as ``gyro_integral_dt_s`` / ``accel_integral_dt_s``): the first
  row after the gap covers only its own interval, the rest of the gap is lost. The inserted rows
  cover ``(t[a], t[b] - integral_dt[b]]`` with the rate interpolated linearly between the mean
  rate before the gap and that after it.
* The span those means average over is chosen per gap and axis among :data:`AVERAGE_S` (20 ms
  to 4 s), as the one whose bridge has the smallest error measured on the record around the
  gap (:func:`_choose_average`); that error is the gap's ``sigma_angle_rad`` /
  ``sigma_dv_m_s``. A vibrating vehicle's rate over a few samples is mostly vibration, which a
  bridge would multiply by the gap's length; the record shows how far to average.
* other ``increments`` records: the closing increment covers the whole gap by the contract; it
  is divided evenly over the inserted rows (constant rate, integral preserved).

Why here (the data layer) and not in the filter: which rows are missing, and what the row
after a dropout covers, is a property of the record and of its logger (the integral_dt
columns), decided at the boundary where the record is validated. The estimator sees an
ordinary record plus, for each bridged span, :class:`ImuGap` statistics of the motion either
side (how much the rate and specific force vary over a span of the gap's length), from which
the application grows the filter's covariance for the unknown motion inside the gap.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np
import pandas as pd

from .._core.errors import DropError
from .drop import IMU_COLUMNS, Drop

__all__ = ["ImuGap", "MAX_BRIDGE_GAP_S", "bridge_gaps", "find_gaps"]

MAX_BRIDGE_GAP_S = 10.0  # s: longest IMU gap bridged
MERGE_S = 0.25  # s: gaps closer than this are one bridged span (a burst of dropouts)
SMALL_GAP_SAMPLES = 10  # at most this many missing samples in all: a small gap (not marked)
GAP_FACTOR = 2.0  # an interval longer than GAP_FACTOR nominal intervals is a gap
# s: candidate spans over which the bridge averages the rate either side of a gap (the one
# with the smallest error measured around the gap is used, per axis: _choose_average)
AVERAGE_S = (0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 4.0)
STEP_S = 0.1  # s: step between the spans on which a bridge's error is measured
LOCAL_S = 3.0  # gap lengths either side of a gap over which its bridge error is measured
INTEGRAL_DT = ("gyro_integral_dt_s", "accel_integral_dt_s")


class ImuGap(NamedTuple):
    """One bridged span of an IMU record (times relative to the drop's epoch)."""

    t_start: float  # s: the last real sample before the span
    t_end: float  # s: the first real sample after it
    row: int  # file data row (1-based) of that first sample after
    missing: int  # samples inserted
    small: bool  # a few samples only: filled, not marked, no covariance growth
    sigma_angle_rad: np.ndarray  # (3,) body: RMS error of the bridged angle increment over it
    sigma_dv_m_s: np.ndarray  # (3,) body: RMS error of the bridged velocity increment over it

    @property
    def length_s(self) -> float:
        return self.t_end - self.t_start


def find_gaps(t: np.ndarray, rate_hz: float) -> list[tuple[int, int]]:
    """Index pairs ``(a, b)`` of bridged spans: ``t[a]`` the last sample before, ``t[b]`` the first
    after; gaps closer than :data:`MERGE_S` merged."""
    dt = np.diff(t)
    ks = np.flatnonzero(dt > GAP_FACTOR / rate_hz)
    spans: list[list[int]] = []
    for k in ks:
        if spans and t[k] - t[spans[-1][1]] < MERGE_S:
            spans[-1][1] = k + 1
        else:
            spans.append([k, k + 1])
    return [(a, b) for a, b in spans]


def _intervals(df: pd.DataFrame, t: np.ndarray, col: str | None) -> np.ndarray:
    """Each row's own integration interval, s (row 0: the median)."""
    dt = np.diff(t, prepend=np.nan)
    dt[0] = np.median(dt[1:])
    if col is not None:
        return df[col].to_numpy(np.float64)
    return dt


def _smoothed(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    kernel = np.ones(n) / n
    return np.column_stack([np.convolve(x[:, i], kernel, mode="valid") for i in range(x.shape[1])])


def _window_means(
    cum: np.ndarray, cum_own: np.ndarray, t: np.ndarray, i: np.ndarray, avg_s: float, before: bool
) -> np.ndarray:
    """Mean rate over the rows in ``(t[i] - avg_s, t[i]]`` (``before``) or
    ``(t[i], t[i] + avg_s]``, from the cumulative increments ``cum`` and own intervals
    ``cum_own`` (row 0 of both zero); at least one row."""
    if before:
        lo = np.minimum(np.searchsorted(t, t[i] - avg_s, side="right"), i - 1)
        lo, hi = np.maximum(lo, 0), i
    else:
        hi = np.maximum(np.searchsorted(t, t[i] + avg_s, side="right") - 1, i + 1)
        lo, hi = i, np.minimum(hi, t.size - 1)
    span = cum_own[hi] - cum_own[lo]
    return (cum[hi] - cum[lo]) / np.where(span > 0, span, 1.0)[:, None]


def _bridge_errors(incr: np.ndarray, own: np.ndarray, t: np.ndarray, a: int, b: int, rate_hz):
    """RMS error of the bridge, measured on the record around the gap, for every candidate
    averaging span of :data:`AVERAGE_S`: the bridge (the mean rate over ``avg`` before the
    span and over ``avg`` after it, their mean times the length) over every span of the gap's
    length, stepped by :data:`STEP_S`, within :data:`LOCAL_S` gap lengths (at least 5 s)
    either side, against the increments the record actually has there. Returns
    ``(len(AVERAGE_S), 3)`` in the unit of ``incr`` (rad for the gyro, m/s for the
    accelerometer), ``inf`` where a candidate could not be measured."""
    length = t[b] - t[a]
    reach = max(LOCAL_S * length, 5.0) + length
    m = int(reach * rate_hz)
    out = np.full((len(AVERAGE_S), 3), np.inf)
    for j, avg in enumerate(AVERAGE_S):
        errs = []
        for lo, hi in ((max(a - m, 1), a + 1), (b + 1, b + 1 + m)):
            seg_t = t[lo:hi]
            if seg_t.size < 4 or seg_t[-1] - seg_t[0] < length + 2.0 * avg:
                continue
            cum = np.vstack([np.zeros(3), np.cumsum(incr[lo + 1 : hi], axis=0)])
            cum_own = np.concatenate([[0.0], np.cumsum(own[lo + 1 : hi])])
            starts = np.arange(seg_t[0] + avg, seg_t[-1] - length - avg, STEP_S)
            if starts.size == 0:
                continue
            i0 = np.searchsorted(seg_t, starts)
            i1 = np.minimum(np.searchsorted(seg_t, starts + length), seg_t.size - 1)
            true = cum[i1] - cum[i0]
            r0 = _window_means(cum, cum_own, seg_t, i0, avg, before=True)
            r1 = _window_means(cum, cum_own, seg_t, i1, avg, before=False)
            errs.append(true - 0.5 * (r0 + r1) * (seg_t[i1] - seg_t[i0])[:, None])
        if errs:
            out[j] = np.sqrt(np.mean(np.vstack(errs) ** 2, axis=0))
    return out


def _choose_average(incr: np.ndarray, own: np.ndarray, t: np.ndarray, a: int, b: int, rate_hz):
    """Per axis, the averaging span of :data:`AVERAGE_S` whose bridge has the smallest error
    measured around the gap (:func:`_bridge_errors`), and that error: ``(avg_s (3,),
    sigma (3,))``. Why choose: a vibrating vehicle's rate over a few samples is mostly
    vibration, which a bridge multiplies by the gap's length (a multicopter: tens of degrees
    over 3 s), while a long average misses a steady turn; the record around the gap says
    which holds, and the error reported is that of the bridge actually used. Without a
    measurable candidate: the shortest span and zero error (as before)."""
    errs = _bridge_errors(incr, own, t, a, b, rate_hz)
    best = np.argmin(errs, axis=0)
    sigma = errs[best, np.arange(3)]
    if not np.all(np.isfinite(sigma)):
        return np.full(3, AVERAGE_S[0]), np.zeros(3)
    return np.asarray(AVERAGE_S)[best], sigma


def bridge_gaps(drop: Drop, max_gap_s: float = MAX_BRIDGE_GAP_S) -> tuple[Drop, list[ImuGap]]:
    """Bridge the IMU record's gaps (see the module docstring).

    Args:
        drop: a drop loaded with ``allow_gaps=True`` (gaps left in ``imu.t``).
        max_gap_s: longest bridged span, s.

    Returns:
        ``(drop, gaps)``: the drop with the bridged IMU table (a boolean ``gap`` column added:
        True on the rows of every span that is not small, real rows inside a merged span
        included) and one warning per bridged span (plus one for all small ones) added to
        ``drop.warnings``; the list of :class:`ImuGap`. A record without gaps comes back as it
        is (no ``gap`` column) with an empty list.

    Raises:
        DropError: a span longer than ``max_gap_s``, naming the IMU file, column ``t`` and the
            row after the gap.
    """
    s = drop.settings
    df = drop.imu
    t = df["t"].to_numpy(np.float64)
    spans = find_gaps(t, s.imu_rate_hz)
    if not spans:
        return drop, []
    file = s.imu_file
    for a, b in spans:
        if t[b] - t[a] > max_gap_s:
            raise DropError(
                f"IMU gap of {t[b] - t[a]:.3f} s from t={t[a] + drop.epoch:.6f} to "
                f"t={t[b] + drop.epoch:.6f} is longer than the {max_gap_s:g} s that can be "
                "bridged (cut the record there, or process the pieces as separate records)",
                file=file,
                column="t",
                row=b + 1,
            )
    kind, rate_hz = s.imu_kind, s.imu_rate_hz
    dt_nom = 1.0 / rate_hz
    ang, spf = IMU_COLUMNS[kind]
    has_idt = kind == "increments" and all(c in df.columns for c in INTEGRAL_DT)
    cols = {"ang": list(ang), "spf": list(spf)}
    own = {
        "ang": _intervals(df, t, INTEGRAL_DT[0] if has_idt else None),
        "spf": _intervals(df, t, INTEGRAL_DT[1] if has_idt else None),
    }
    vals = {g: df[c].to_numpy(np.float64) for g, c in cols.items()}
    rates = {g: vals[g] / own[g][:, None] if kind == "increments" else vals[g] for g in vals}

    pieces, notes, gaps, small = [], [], [], []
    start = 0
    for a, b in spans:
        inserted_here = 0
        pieces.append((df.iloc[start : a + 1], False))
        chunk = []
        # every sub-gap of the span (interval > GAP_FACTOR nominal) gets its own rows
        sub = [k for k in range(a, b) if t[k + 1] - t[k] > GAP_FACTOR * dt_nom]
        choice = {
            g: _choose_average(_incr(vals[g], own[g], kind), own[g], t, a, b, rate_hz)
            for g in ("ang", "spf")
        }
        avg = {g: c[0] for g, c in choice.items()}
        prev = a
        for k in sub:
            chunk.append(df.iloc[prev + 1 : k + 1])
            new, replaced = _bridge_rows(
                df, t, k, kind, has_idt, cols, vals, rates, own, dt_nom, avg
            )
            chunk.append(new)
            inserted_here += len(new)
            if replaced is not None:  # the closing row's increment divided evenly
                chunk.append(replaced)
                prev = k + 1
            else:
                prev = k
        chunk.append(df.iloc[prev + 1 : b])
        start = max(prev + 1, b)
        is_small = inserted_here <= SMALL_GAP_SAMPLES
        pieces.append((pd.concat(chunk, ignore_index=True), not is_small))
        gap = ImuGap(
            float(t[a]),
            float(t[b]),
            b + 1,
            inserted_here,
            is_small,
            choice["ang"][1],
            choice["spf"][1],
        )
        gaps.append(gap)
        if is_small:
            small.append(gap)
        else:
            notes.append(
                f"{file}: bridged an IMU gap of {gap.length_s:.3f} s from "
                f"t={t[a] + drop.epoch:.6f} to t={t[b] + drop.epoch:.6f} (before row {b + 1}"
                f"{f', {len(sub)} dropouts' if len(sub) > 1 else ''}) with {inserted_here} "
                f"samples at {rate_hz:g} Hz of constant-rate increments; the covariance is "
                "grown for the gap's length and GPS continues across it (the trajectory's "
                "'gap' column marks these samples)"
            )
    pieces.append((df.iloc[start:], False))
    out = pd.concat([p for p, _ in pieces], ignore_index=True)
    mark = np.concatenate([np.full(len(p), m, bool) for p, m in pieces])
    if small:
        spans_txt = ", ".join(
            f"{g.t_start + drop.epoch:.3f}..{g.t_end + drop.epoch:.3f} s" for g in small[:8]
        )
        notes.append(
            f"{file}: filled {len(small)} small IMU gap(s) of at most {SMALL_GAP_SAMPLES} missing "
            f"samples ({sum(g.missing for g in small)} samples in all: {spans_txt}"
            f"{', ...' if len(small) > 8 else ''}) with constant-rate increments"
        )
    out["gap"] = mark
    return dataclasses.replace(drop, imu=out, warnings=(*drop.warnings, *notes)), gaps


def _incr(v: np.ndarray, own: np.ndarray, kind: str) -> np.ndarray:
    return v if kind == "increments" else v * own[:, None]


def _mean_rate(rates: np.ndarray, own: np.ndarray, t: np.ndarray, k: int, avg_s, before: bool):
    """Per axis, the mean rate over the rows in ``(t[k] - avg, t[k]]`` (``before``) or
    ``[t[k], t[k] + avg)``, weighted by each row's own interval (at least one row)."""
    out = np.empty(3)
    for i, avg in enumerate(np.broadcast_to(avg_s, (3,))):
        if before:
            sel = slice(min(int(np.searchsorted(t, t[k] - avg, side="right")), k), k + 1)
        else:
            sel = slice(k, max(int(np.searchsorted(t, t[k] + avg, side="left")), k + 1))
        w = own[sel]
        out[i] = np.sum(rates[sel, i] * w) / np.sum(w)
    return out


def _bridge_rows(df, t, k, kind, has_idt, cols, vals, rates, own, dt_nom, avg):
    """Rows bridging the interval ``(t[k], t[k+1])``; with plain increments also the closing
    row ``k + 1`` with its share of its increment (else None). ``avg``: per sensor group, the
    (3,) spans over which the rate either side is averaged (:func:`_choose_average`)."""
    b = k + 1
    if has_idt:
        covered_to = t[b] - max(own["ang"][b], 0.0)
    else:
        covered_to = t[b]
    span = covered_to - t[k]
    n = max(int(round(span / dt_nom)), 1)
    frac = np.arange(1, n + 1) / n
    t_new = t[k] + span * frac
    if kind == "increments" and not has_idt:
        t_new = t_new[:-1]  # the last one is the closing row itself
    m = len(t_new)
    new = pd.DataFrame({c: np.full(m, np.nan) for c in df.columns})
    new["t"] = t_new
    replaced = None
    for g in ("ang", "spf"):
        c = cols[g]
        if kind == "rates":
            r0 = _mean_rate(rates[g], own[g], t, k, avg[g], before=True)
            r1 = _mean_rate(rates[g], own[g], t, b, avg[g], before=False)
            new[c] = r0 + (r1 - r0) * frac[:m, None]
        elif has_idt:
            r0 = _mean_rate(rates[g], own[g], t, k, avg[g], before=True)
            r1 = _mean_rate(rates[g], own[g], t, b, avg[g], before=False)
            mid = (np.arange(n) + 0.5) / n
            new[c] = (r0 + (r1 - r0) * mid[:, None]) * (span / n)
            new[INTEGRAL_DT[0 if g == "ang" else 1]] = span / n
        else:
            share = vals[g][b] / n
            new[c] = np.broadcast_to(share, (m, 3))
            if replaced is None:
                replaced = df.iloc[[b]].copy()
            replaced[c] = share[None, :]
    for c in df.columns:
        if c not in new or new[c].isna().all():
            if c != "t" and c not in (*cols["ang"], *cols["spf"]):
                new[c] = df[c].iloc[b]
    return new, replaced
