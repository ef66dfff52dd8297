"""Validation (and opt-in repair) of drop settings and tables at the I/O boundary.

Everything here raises one `DropError` naming the file, the column (or ``drop.toml`` key) and the
1-based data row. The numerical core downstream assumes what is checked here.

Rules and thresholds (``load_drop`` and ``write_drop`` apply them):

``drop.toml``
    ``schema == "pdpas-drop/1"``; required: ``[time].first_motion``, ``[origin]`` ``lat_deg``,
    ``lon_deg``, ``h_m``, ``[imu]`` ``file``, ``kind`` (``"increments"`` or ``"rates"``),
    ``rate_hz`` (> 0), ``[gps].file``; numbers must be TOML numbers (``rate_hz = "200"`` is an
    error), vectors 3 numbers; ``first_motion <= exit <= impact``; ``stationary.start < end``;
    ``|lat_deg| <= 90``, ``-180 <= lon_deg <= 360``.
Every table
    the contract's columns present, no duplicate column; at least one data row (IMU: two);
    numeric values; no inf; no NaN (see repair); ``t`` strictly increasing (a duplicate or a step
    back is an error, never repaired); pitch within +-90 deg, other angles within +-360 deg.
IMU
    median sample interval within 10 % of ``1 / rate_hz`` (a 10x oversampled file fails);
    no interval longer than ``2 / rate_hz`` (a gap, reported with its time); angular rate
    (``|omega|`` or ``|dtheta| / dt``) at most ``MAX_RATE_RAD_S = 35`` rad/s (~2000 deg/s: more
    means deg/s in a rad/s column); median specific force (``|f|`` or ``|dv| / dt``) not within
    [0.5, 2.0] (that is g units; m/s^2 gives ~9.8).
GPS, 1553 bus, truth
    ``|lat_deg| <= 90`` and ``-180 <= lon_deg <= 360`` in every row; *radians rule*: if every
    ``|lat_deg| <= pi/2`` and every ``|lon_deg| <= pi`` while the median position is more than
    2 deg (in latitude or longitude) from ``[origin]``, the columns hold radians. GPS sigmas
    (``pos_sigma_m``, ``vel_sigma_m_s``) must be > 0. The ``[reference]`` table (another
    system's solution) is checked like these (geodetic rules, angle ranges).
``kind``, ``[target]``, ``[reference]`` (optional)
    top-level ``kind`` is ``"drop"`` (default) or ``"flight"``; a flight may leave out ``[time]``
    and ``first_motion`` (the record then starts at its first IMU sample) and must not name an
    ``[aircraft].file`` (a flight has no aircraft phase). ``[target]``: exactly one of
    ``lat_deg`` + ``lon_deg`` (``h_m`` optional; latitude within +-90, longitude -180..360) or
    ``crs`` (non-empty string) + ``easting_m`` + ``northing_m``; ``radius_m`` a list of numbers
    > 0. ``[reference]``: ``file`` (inside the folder) required, ``source`` a string.

Repairs (only with ``repair=True``; each one is reported, nothing is changed silently)
    NaN rows, when at most 1 % of a table's rows: in GPS, 1553, tilt, KTM and truth tables the rows
    are dropped (a missing GPS row is an outage, which the contract allows). In the IMU, rows
    with a NaN value (``t`` finite) are filled by linear interpolation in time of the neighbouring
    valid samples: of the values for rates, of the mean rate ``v / dt`` at interval mid-points for
    increments (then multiplied by the row's own ``dt``); NaN rows at the start or end have no
    neighbour on one side and are dropped (for increments the row before the first valid
    increment is kept as the record's start, whose own increment is unused, when it has no NaN).
    A NaN IMU time is never repaired.
    IMU gaps up to ``MAX_REPAIR_GAP_S = 1`` s: the gap ``T`` is split into
    ``n = round(T * rate_hz)`` equal intervals. Rates are interpolated linearly between the
    samples bracketing the gap.
    For increments, the contract defines the row after the gap as the integral over the whole
    gap ``(t[k-1], t[k]]``, so it is divided evenly over the ``n`` sub-intervals: the total angle
    and velocity change are preserved exactly (a constant rate over the gap is assumed, as an
    integrator stepping over the gap would). Extra, non-contract columns of inserted rows are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from .._core.errors import DropError
from .drop import (
    IMU_COLUMNS,
    OPTIONAL_COLUMNS,
    SCHEMA,
    TABLE_COLUMNS,
    DropSettings,
    Origin,
    TargetSettings,
)

MAX_NAN_FRACTION = 0.01  # repair=True fixes NaN rows only up to this fraction of a table
MAX_REPAIR_GAP_S = 1.0  # s: longest IMU gap repair=True fills
GAP_FACTOR = 2.0  # an IMU interval longer than GAP_FACTOR / rate_hz is a gap
RATE_TOLERANCE = 0.10  # relative: median sample rate vs [imu].rate_hz
MAX_RATE_RAD_S = 35.0  # rad/s (~2000 deg/s): beyond any IMU's range
G_UNITS_RANGE = (0.5, 2.0)  # median |f| in this range means g units, not m/s^2
RADIANS_DISTANCE_DEG = 2.0  # radians rule: data within +-pi but this far from [origin]

TOML = "drop.toml"


# --------------------------------------------------------------------------------------------
# drop.toml


def _toml_error(message: str, key: str | None = None) -> DropError:
    return DropError(message, file=TOML, column=key)


def _f(x) -> str:
    """A number as Python writes a float (shortest round-trip repr, no numpy type name)."""
    return repr(float(x))


def _describe(v: Any) -> str:
    return f"{type(v).__name__} {v!r}"


def _table(raw: dict, name: str, required: bool) -> dict | None:
    if name not in raw:
        if required:
            raise _toml_error(f"missing required table [{name}]", name)
        return None
    tbl = raw[name]
    if not isinstance(tbl, dict):
        raise _toml_error(f"must be a table [{name}], got {_describe(tbl)}", name)
    return tbl


def _value(tbl: dict | None, table: str, key: str, kind: str, required: bool = False):
    path = f"{table}.{key}" if table else key
    if tbl is None or key not in tbl:
        if required:
            raise _toml_error("missing required key", path)
        return None
    v = tbl[key]
    if kind == "str":
        if not isinstance(v, str):
            raise _toml_error(f"must be a string, got {_describe(v)}", path)
        return v
    if kind == "file":
        if not isinstance(v, str) or not v.strip():
            raise _toml_error(f"must be a file name (string), got {_describe(v)}", path)
        if v.startswith(("/", "\\")) or ".." in v.replace("\\", "/").split("/"):
            raise _toml_error(f"must name a file inside the drop folder, got {v!r}", path)
        return v
    if kind == "float":
        return _number(v, path)
    if kind == "vec3":
        if not isinstance(v, list | tuple) or len(v) != 3:
            raise _toml_error(f"must be a list of 3 numbers, got {_describe(v)}", path)
        return tuple(_number(x, path) for x in v)
    raise AssertionError(kind)


def _number(v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _toml_error(f"must be a number, got {_describe(v)}", path)
    if not math.isfinite(v):
        raise _toml_error(f"must be finite, got {v!r}", path)
    return float(v)


def parse_settings(raw: dict) -> DropSettings:
    """Check a parsed ``drop.toml`` and return its settings (times absolute, as in the file).

    ``tilt_file`` is taken from ``[aircraft].tilt`` only; the loader adds a ``tilt.csv`` found in
    the folder.
    """
    if not isinstance(raw, dict):
        raise _toml_error("the document must be a TOML table")
    schema = _value(raw, "", "schema", "str", required=True)
    if schema != SCHEMA:
        raise _toml_error(f"unknown schema {schema!r} (this reader knows {SCHEMA!r})", "schema")
    name = _value(raw, "", "name", "str")
    record_kind = _value(raw, "", "kind", "str")
    if record_kind is None:
        record_kind = "drop"
    if record_kind not in ("drop", "flight"):
        raise _toml_error(f"must be 'drop' or 'flight', got {record_kind!r}", "kind")
    flight = record_kind == "flight"

    time = _table(raw, "time", required=not flight)
    first_motion = _value(time, "time", "first_motion", "float", required=not flight)
    exit_ = _value(time, "time", "exit", "float")
    impact = _value(time, "time", "impact", "float")
    if exit_ is not None and first_motion is not None and exit_ < first_motion:
        raise _toml_error(
            f"exit ({exit_!r}) is before first_motion ({first_motion!r})", "time.exit"
        )
    before = exit_ if exit_ is not None else first_motion
    if impact is not None and before is not None and impact < before:
        raise _toml_error("impact is before exit / first_motion", "time.impact")

    org = _table(raw, "origin", required=True)
    lat0 = _value(org, "origin", "lat_deg", "float", required=True)
    lon0 = _value(org, "origin", "lon_deg", "float", required=True)
    h0 = _value(org, "origin", "h_m", "float", required=True)
    if abs(lat0) > 90.0:
        raise _toml_error(f"latitude must be within +-90 deg (got {lat0!r})", "origin.lat_deg")
    if not -180.0 <= lon0 <= 360.0:
        raise _toml_error(
            f"longitude must be within -180..360 deg (got {lon0!r})", "origin.lon_deg"
        )

    imu = _table(raw, "imu", required=True)
    imu_file = _value(imu, "imu", "file", "file", required=True)
    kind = _value(imu, "imu", "kind", "str", required=True)
    if kind not in IMU_COLUMNS:
        raise _toml_error(f"must be 'increments' or 'rates', got {kind!r}", "imu.kind")
    rate_hz = _value(imu, "imu", "rate_hz", "float", required=True)
    if rate_hz <= 0.0:
        raise _toml_error(f"must be > 0 (got {rate_hz!r})", "imu.rate_hz")
    priors = {}
    for key in (
        "gyro_arw_deg_rt_h",
        "gyro_bias_instability_deg_h",
        "accel_vrw_m_s_rt_h",
        "accel_bias_instability_mg",
    ):
        priors[key] = _value(imu, "imu", key, "float")
        if priors[key] is not None and priors[key] < 0.0:
            raise _toml_error(f"must be >= 0 (got {priors[key]!r})", f"imu.{key}")
    # optional full-scale ranges (beyond the contract; app/_saturation.py reads them)
    for key in ("gyro_range_deg_s", "accel_range_g"):
        value = _value(imu, "imu", key, "float")
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise _toml_error(f"must be a positive number (got {value!r})", f"imu.{key}")

    gps = _table(raw, "gps", required=True)
    gps_file = _value(gps, "gps", "file", "file", required=True)
    lever = _value(gps, "gps", "lever_arm_m", "vec3")

    air = _table(raw, "aircraft", required=False)
    aircraft_file = _value(air, "aircraft", "file", "file")
    antenna = _value(air, "aircraft", "antenna_to_load_station_m", "vec3")
    tilt_file = _value(air, "aircraft", "tilt", "file")
    if flight and aircraft_file is not None:
        raise _toml_error(
            "a flight (kind = 'flight') has no aircraft phase: remove [aircraft].file or set "
            "kind = 'drop'",
            "aircraft.file",
        )

    st = _table(raw, "stationary", required=False)
    stationary = None
    if st is not None:
        start = _value(st, "stationary", "start", "float", required=True)
        end = _value(st, "stationary", "end", "float", required=True)
        if not start < end:
            raise _toml_error(f"start ({start!r}) must be before end ({end!r})", "stationary.end")
        stationary = (start, end)

    truth = _table(raw, "truth", required=False)
    ktm_file = _value(truth, "truth", "ktm", "file")
    truth_file = _value(truth, "truth", "truth", "file")

    target = _parse_target(_table(raw, "target", required=False))
    ref = _table(raw, "reference", required=False)
    reference_file = _value(ref, "reference", "file", "file", required=ref is not None)
    reference_source = _value(ref, "reference", "source", "str")

    return DropSettings(
        schema=schema,
        name=name,
        kind=record_kind,
        first_motion=first_motion,
        exit=exit_,
        impact=impact,
        origin=Origin(lat0, lon0, h0),
        imu_file=imu_file,
        imu_kind=kind,
        imu_rate_hz=rate_hz,
        gps_file=gps_file,
        gps_lever_arm_m=lever if lever is not None else (0.0, 0.0, 0.0),
        aircraft_file=aircraft_file,
        antenna_to_load_station_m=antenna,
        tilt_file=tilt_file,
        stationary=stationary,
        ktm_file=ktm_file,
        truth_file=truth_file,
        target=target,
        reference_file=reference_file,
        reference_source=reference_source,
        raw=raw,
        **priors,
    )


def _parse_target(tbl: dict | None) -> TargetSettings | None:
    """``[target]``: exactly one of the geodetic and the projected form (see the docstring)."""
    if tbl is None:
        return None
    geo = [k for k in ("lat_deg", "lon_deg", "h_m") if k in tbl]
    proj = [k for k in ("crs", "easting_m", "northing_m") if k in tbl]
    if geo and proj:
        raise _toml_error(
            f"give either lat_deg/lon_deg or crs/easting_m/northing_m, not both (found "
            f"{', '.join(geo + proj)})",
            f"target.{proj[0]}",
        )
    if not geo and not proj:
        raise _toml_error(
            "needs lat_deg and lon_deg, or crs, easting_m and northing_m", "target.lat_deg"
        )
    radius = ()
    if "radius_m" in tbl:
        r = tbl["radius_m"]
        if not isinstance(r, list | tuple):
            raise _toml_error(f"must be a list of numbers, got {_describe(r)}", "target.radius_m")
        radius = tuple(_number(x, "target.radius_m") for x in r)
        if any(x <= 0.0 for x in radius):
            raise _toml_error(f"radii must be > 0 (got {list(radius)!r})", "target.radius_m")
    if geo:
        lat = _value(tbl, "target", "lat_deg", "float", required=True)
        lon = _value(tbl, "target", "lon_deg", "float", required=True)
        h = _value(tbl, "target", "h_m", "float")
        if abs(lat) > 90.0:
            raise _toml_error(f"latitude must be within +-90 deg (got {lat!r})", "target.lat_deg")
        if not -180.0 <= lon <= 360.0:
            raise _toml_error(
                f"longitude must be within -180..360 deg (got {lon!r})", "target.lon_deg"
            )
        return TargetSettings(lat_deg=lat, lon_deg=lon, h_m=h, radius_m=radius)
    crs = _value(tbl, "target", "crs", "str", required=True)
    if not crs.strip():
        raise _toml_error("must name a CRS (such as 'EPSG:32611'), got ''", "target.crs")
    easting = _value(tbl, "target", "easting_m", "float", required=True)
    northing = _value(tbl, "target", "northing_m", "float", required=True)
    return TargetSettings(crs=crs, easting_m=easting, northing_m=northing, radius_m=radius)


# --------------------------------------------------------------------------------------------
# tables


@dataclass
class Table:
    """A table being validated, with the file row of each of its rows (for error messages)."""

    name: str  # "imu", "gps", "bus1553", "tilt", "ktm", "truth", "reference"
    file: str  # as named in messages, e.g. "gps.csv"
    df: pd.DataFrame
    rows: np.ndarray  # (N,) int: 1-based data row in the file of each df row
    line_offset: int | None = None  # CSV: line = row + line_offset; None for Parquet / memory

    @classmethod
    def from_frame(cls, name: str, file: str, df: pd.DataFrame, line_offset=None) -> Table:
        df = df.reset_index(drop=True)
        return cls(name, file, df, np.arange(1, len(df) + 1), line_offset)

    def error(self, message: str, column: str | None = None, i: int | None = None) -> DropError:
        row = None if i is None else int(self.rows[i])
        line = None if row is None or self.line_offset is None else row + self.line_offset
        return DropError(message, file=self.file, column=column, row=row, line=line)

    def take(self, idx: np.ndarray) -> Table:
        df = self.df.iloc[idx].reset_index(drop=True)
        return Table(self.name, self.file, df, self.rows[idx], self.line_offset)

    def rows_text(self, idx: np.ndarray, limit: int = 5) -> str:
        r = [str(int(x)) for x in self.rows[idx][:limit]]
        return ", ".join(r) + (", ..." if len(idx) > limit else "")


def required_columns(name: str, imu_kind: str | None = None) -> tuple[str, ...]:
    if name == "imu":
        ang, spf = IMU_COLUMNS[imu_kind]
        return ("t", *ang, *spf)
    return TABLE_COLUMNS[name]


def check_table(
    tab: Table,
    settings: DropSettings,
    *,
    repair: bool,
    notes: list[str] | None = None,
    allow_gaps: bool = False,
) -> Table:
    """Validate (and with ``repair`` fix) one table; returns it with checked columns as float64.

    Args:
        tab: the table as read; ``t`` on any clock (absolute when loading).
        settings: the drop's settings (IMU kind and rate, origin).
        repair: fix what the module docstring lists as recoverable, one note per repair.
        notes: list receiving the repair notes.
        allow_gaps: leave IMU gaps (intervals over ``GAP_FACTOR / rate_hz``) as they are,
            neither an error nor filled: for importers that write a logger's dropouts into the
            folder as gaps in ``t`` (and report them); every other rule still applies.
    """
    notes = [] if notes is None else notes
    required = required_columns(tab.name, settings.imu_kind)
    dup = tab.df.columns[tab.df.columns.duplicated()]
    if len(dup):
        raise tab.error("duplicate column", str(dup[0]))
    for col in required:
        if col not in tab.df.columns:
            found = ", ".join(map(str, tab.df.columns))
            raise tab.error(f"missing required column (found: {found})", col)
    columns = [*required, *(c for c in OPTIONAL_COLUMNS.get(tab.name, ()) if c in tab.df.columns)]

    min_rows = 2 if tab.name == "imu" else 1
    if len(tab.df) < min_rows:
        raise tab.error(f"no data: {len(tab.df)} rows (at least {min_rows} needed)")

    tab = _check_numeric(tab, columns)
    values = tab.df[columns].to_numpy(dtype=np.float64)
    inf = np.isinf(values)
    if inf.any():
        i, j = np.argwhere(inf)[0]
        raise tab.error(f"value is {_f(values[i, j])} (must be finite)", columns[j], i)
    tab = _check_nan(tab, columns, values, repair, notes)
    _check_time(tab)

    if tab.name == "imu":
        tab = _check_imu(tab, settings, repair, notes, allow_gaps)
    if tab.name in ("gps", "bus1553", "truth", "reference"):
        _check_geodetic(tab, settings.origin)
    if tab.name == "gps":
        for col in OPTIONAL_COLUMNS["gps"]:
            if col in tab.df.columns:
                v = tab.df[col].to_numpy()
                bad = np.flatnonzero(v <= 0.0)
                if len(bad):
                    i = bad[0]
                    raise tab.error(f"sigma must be > 0 (got {_f(v[i])})", col, i)
    _check_angles(tab)
    return tab


def _check_numeric(tab: Table, columns: list[str]) -> Table:
    df = tab.df.copy()
    for col in columns:
        s = df[col]
        if pd.api.types.is_bool_dtype(s) or not pd.api.types.is_numeric_dtype(s):
            num = pd.to_numeric(s, errors="coerce")
            bad = np.flatnonzero(num.isna().to_numpy() & s.notna().to_numpy())
            if len(bad) or pd.api.types.is_bool_dtype(s):
                i = int(bad[0]) if len(bad) else 0
                raise tab.error(f"non-numeric value {s.iloc[i]!r}", col, i)
            s = num
        df[col] = s.to_numpy(dtype=np.float64)
    return Table(tab.name, tab.file, df, tab.rows, tab.line_offset)


def _check_nan(tab: Table, columns, values: np.ndarray, repair: bool, notes: list[str]) -> Table:
    nan = np.isnan(values)
    if not nan.any():
        return tab
    bad_rows = np.flatnonzero(nan.any(axis=1))
    i, j = np.argwhere(nan)[0]
    n, limit = len(bad_rows), MAX_NAN_FRACTION * len(values)
    if tab.name == "imu" and np.isnan(values[:, 0]).any():
        i = int(np.flatnonzero(np.isnan(values[:, 0]))[0])
        raise tab.error("time is NaN (an IMU time is never repaired)", "t", i)
    if not repair or n > limit:
        hint = (
            f"{n} rows have NaN, more than the {MAX_NAN_FRACTION:.0%} that repair=True may fix"
            if n > limit
            else "load with repair=True to repair such rows"
        )
        raise tab.error(f"value is NaN ({hint})", columns[j], i)
    if tab.name != "imu":
        keep = np.flatnonzero(~nan.any(axis=1))
        notes.append(
            f"{tab.file}: dropped {n} rows with NaN values (rows {tab.rows_text(bad_rows)})"
        )
        return tab.take(keep)
    return _interpolate_imu_nan(tab, columns, values, nan.any(axis=1), notes)


def _interpolate_imu_nan(tab: Table, columns, values, nan_row: np.ndarray, notes) -> Table:
    t = values[:, 0]
    v = values[:, 1:]
    increments = tab.name == "imu" and columns[1] == "dthx"
    if increments:
        dt = np.diff(t)
        if np.any(dt <= 0):
            _check_time(tab)  # raises with the row
        rate = np.full_like(v, np.nan)
        rate[1:] = v[1:] / dt[:, None]
        ok = ~nan_row
        ok[0] = False  # row 0's increment has no interval
        tm = np.concatenate([[t[0]], 0.5 * (t[1:] + t[:-1])])
    else:
        rate, ok, tm = v, ~nan_row, t
    good = np.flatnonzero(ok)
    if len(good) < 2:
        raise tab.error("too few valid IMU samples to interpolate NaN rows", columns[1])
    lo, hi = good[0], good[-1]
    interior = np.flatnonzero(nan_row[lo : hi + 1]) + lo
    n_edge = int(nan_row[:lo].sum() + nan_row[hi + 1 :].sum())
    df = tab.df.copy()
    if len(interior):
        for c, col in enumerate(columns[1:]):
            fill = np.interp(tm[interior], tm[good], rate[good, c])
            if increments:
                fill = fill * (t[interior] - t[interior - 1])
            arr = df[col].to_numpy(dtype=np.float64, copy=True)
            arr[interior] = fill
            df[col] = arr
        how = "mean rate v/dt" if increments else "values"
        notes.append(
            f"{tab.file}: filled {len(interior)} rows with NaN values (rows "
            f"{tab.rows_text(interior)}) by linear interpolation in time of the neighbouring {how}"
        )
    out = Table(tab.name, tab.file, df, tab.rows, tab.line_offset)
    if n_edge:
        # Increments: the sample before the first valid increment starts the record (its own
        # increment is unused), so it is kept when it has no NaN.
        first = lo - 1 if increments and lo >= 1 and not nan_row[lo - 1] else lo
        keep = np.arange(first, hi + 1)
        gone = np.setdiff1d(np.arange(len(t)), keep)
        notes.append(
            f"{tab.file}: dropped {len(gone)} rows at the start/end without valid neighbours "
            f"(rows {tab.rows_text(gone)})"
        )
        out = out.take(keep)
    return out


def _check_time(tab: Table) -> None:
    t = tab.df["t"].to_numpy(dtype=np.float64)
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if len(bad):
        i = bad[0] + 1
        if dt[bad[0]] == 0.0:
            raise tab.error(f"duplicate time t={_f(t[i])} (same as the previous row)", "t", i)
        raise tab.error(f"time goes backwards: t={_f(t[i])} after t={_f(t[i - 1])}", "t", i)


def _check_imu(
    tab: Table, settings: DropSettings, repair: bool, notes: list[str], allow_gaps: bool = False
) -> Table:
    kind, rate_hz = settings.imu_kind, settings.imu_rate_hz
    ang, spf = IMU_COLUMNS[kind]
    t = tab.df["t"].to_numpy()
    dt = np.diff(t)
    dt_nom = 1.0 / rate_hz
    measured = 1.0 / float(np.median(dt))
    if abs(measured / rate_hz - 1.0) > RATE_TOLERANCE:
        raise tab.error(
            f"median sample rate {measured:.6g} Hz is far from imu.rate_hz = {rate_hz:g} Hz "
            f"(tolerance {RATE_TOLERANCE:.0%})",
            "t",
        )
    gaps = np.flatnonzero(dt > GAP_FACTOR * dt_nom)
    if len(gaps) and not allow_gaps:
        k = gaps[0] + 1
        too_long = dt[gaps] > MAX_REPAIR_GAP_S
        if not repair or too_long.any():
            if repair:
                k = gaps[too_long][0] + 1
            why = (
                f"longer than the {MAX_REPAIR_GAP_S:g} s repair=True may fill"
                if repair
                else f"load with repair=True to fill gaps up to {MAX_REPAIR_GAP_S:g} s"
            )
            raise tab.error(
                f"IMU gap of {dt[k - 1]:.6g} s ({dt[k - 1] * rate_hz:.1f} sample intervals) "
                f"from t={_f(t[k - 1])} to t={_f(t[k])} ({why})",
                "t",
                k,
            )
        tab = _fill_gaps(tab, gaps + 1, kind, rate_hz, notes)
        t = tab.df["t"].to_numpy()
        dt = np.diff(t)

    w = tab.df[list(ang)].to_numpy()
    f = tab.df[list(spf)].to_numpy()
    if kind == "increments":
        w, f = w[1:] / dt[:, None], f[1:] / dt[:, None]  # row 0 has no interval
        offset = 1
    else:
        offset = 0
    wn = np.linalg.norm(w, axis=1)
    bad = np.flatnonzero(wn > MAX_RATE_RAD_S)
    if len(bad):
        i = bad[0]
        what = "|dtheta|/dt" if kind == "increments" else "|omega|"
        raise tab.error(
            f"angular rate {what} = {wn[i]:.4g} rad/s exceeds {MAX_RATE_RAD_S:g} rad/s: "
            "is it in deg/s (the contract's unit is rad)?",
            ang[int(np.argmax(np.abs(w[i])))],
            i + offset,
        )
    med = float(np.median(np.linalg.norm(f, axis=1)))
    if G_UNITS_RANGE[0] <= med <= G_UNITS_RANGE[1]:
        what = "|dv|/dt" if kind == "increments" else "|f|"
        raise tab.error(
            f"median specific force {what} = {med:.4g}: looks like g units, the contract's unit "
            "is m/s^2 (~9.8 at rest)",
            ",".join(spf),
        )
    return tab


def _fill_gaps(tab: Table, ks: np.ndarray, kind: str, rate_hz: float, notes: list[str]) -> Table:
    """Split each gap (t[k-1], t[k]] into n equal intervals (see the module docstring)."""
    df = tab.df
    ang, spf = IMU_COLUMNS[kind]
    cols = ["t", *ang, *spf]
    t = df["t"].to_numpy()
    pieces, rows, start = [], [], 0
    for k in ks:
        pieces.append(df.iloc[start:k])
        rows.append(tab.rows[start:k])
        T = t[k] - t[k - 1]
        n = max(2, round(T * rate_hz))
        frac = np.arange(1, n) / n
        new = pd.DataFrame({c: np.full(n - 1, np.nan) for c in df.columns})
        new["t"] = t[k - 1] + T * frac
        a, b = df.iloc[k - 1], df.iloc[k]
        after = df.iloc[[k]].copy()
        for c in cols[1:]:
            if kind == "rates":
                new[c] = a[c] + (b[c] - a[c]) * frac
            else:
                new[c] = b[c] / n
                after[c] = b[c] / n
        pieces += [new, after]
        rows += [np.full(n, tab.rows[k])]
        start = k + 1
        how = (
            "linearly interpolated rates"
            if kind == "rates"
            else "its closing increment divided evenly (integral preserved)"
        )
        notes.append(
            f"{tab.file}: filled an IMU gap of {T:.6g} s from t={_f(t[k - 1])} to t={_f(t[k])} "
            f"(row {tab.rows[k]}) with {n - 1} samples at {rate_hz:g} Hz: {how}"
        )
    pieces.append(df.iloc[start:])
    rows.append(tab.rows[start:])
    out = pd.concat(pieces, ignore_index=True)
    return Table(tab.name, tab.file, out, np.concatenate(rows), tab.line_offset)


def _check_geodetic(tab: Table, origin: Origin) -> None:
    lat = tab.df["lat_deg"].to_numpy()
    lon = tab.df["lon_deg"].to_numpy()
    bad = np.flatnonzero(np.abs(lat) > 90.0)
    if len(bad):
        raise tab.error(f"latitude {_f(lat[bad[0]])} is outside +-90 deg", "lat_deg", bad[0])
    bad = np.flatnonzero((lon < -180.0) | (lon > 360.0))
    if len(bad):
        raise tab.error(f"longitude {_f(lon[bad[0]])} is outside -180..360 deg", "lon_deg", bad[0])
    if np.all(np.abs(lat) <= math.pi / 2) and np.all(np.abs(lon) <= math.pi):
        dlat = abs(float(np.median(lat)) - origin.lat_deg)
        dlon = abs((float(np.median(lon)) - origin.lon_deg + 180.0) % 360.0 - 180.0)
        if max(dlat, dlon) > RADIANS_DISTANCE_DEG:
            raise tab.error(
                f"latitudes and longitudes all lie within +-pi/2 and +-pi and are "
                f"{max(dlat, dlon):.3g} deg from [origin] ({origin.lat_deg:g}, "
                f"{origin.lon_deg:g}): they look like radians, the contract's unit is degrees",
                "lat_deg",
            )


def _check_angles(tab: Table) -> None:
    for col in ("roll_deg", "pitch_deg", "yaw_deg", "heading_deg"):
        if col not in tab.df.columns or not pd.api.types.is_numeric_dtype(tab.df[col]):
            continue
        v = tab.df[col].to_numpy(dtype=np.float64)
        lim = 90.0 if col == "pitch_deg" else 360.0
        bad = np.flatnonzero(np.abs(v) > lim)
        if len(bad):
            raise tab.error(f"angle {_f(v[bad[0]])} deg is outside +-{lim:g} deg", col, bad[0])
