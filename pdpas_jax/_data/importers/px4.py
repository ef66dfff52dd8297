"""PX4 flight logs -> a ``kind = "flight"`` drop: a ``.ulg`` file (read with pyulog) or a folder
of the CSV files PX4's ``ulog2csv`` writes (``<log>_<topic>_<instance>.csv``, read with pandas).

Mapping (PX4 uORB topics; every time is the topic's ``timestamp``, us on the autopilot's boot
clock, written as s; body frame FRD, navigation frame NED, as the contract's):

- ``sensor_combined`` -> ``imu.csv``. Its ``gyro_rad`` and ``accelerometer_m_s2`` are the
  sensor's integrals divided by their integration intervals ``gyro_integral_dt`` and
  ``accelerometer_integral_dt`` (us), so the increments are ``dtheta = gyro_rad * gyro_integral_dt
  * 1e-6`` (rad) and ``dv = accelerometer_m_s2 * accelerometer_integral_dt * 1e-6`` (m/s)
  (``kind = "increments"``); a log without the intervals gives ``kind = "rates"``. The intervals
  are kept as the extra columns ``gyro_integral_dt_s`` and ``accel_integral_dt_s``. Normally an
  interval equals the step between timestamps; after a logger dropout it does not (the integral
  then covers only the last interval, the rest of the gap is lost), which is reported.
- ``vehicle_gps_position`` -> ``gps.csv`` (a log without it but with the receiver's own
  ``sensor_gps``: that topic, with a note): only fixes with ``fix_type >= 3`` (3-D or better);
  ``lat``, ``lon`` (1e-7 deg), ``alt_ellipsoid`` (mm; when absent or zero, ``alt`` (mm, MSL) with a
  warning), ``vel_n_m_s, vel_e_m_s, vel_d_m_s``; ``eph`` -> ``pos_sigma_m`` (``epv`` in the extra
  column ``pos_sigma_d_m``), ``s_variance_m_s`` (a speed accuracy in m/s despite its name) ->
  ``vel_sigma_m_s``. PX4 1.14 and later log the position as ``latitude_deg``, ``longitude_deg``
  (deg, float64), ``altitude_ellipsoid_m`` and ``altitude_msl_m`` (m) instead of ``lat``, ``lon``,
  ``alt_ellipsoid``, ``alt``; either layout is read (`_GPS_LAYOUTS`). Fixes without valid velocity
  (``vel_ned_valid = 0``) or with a non-positive accuracy are left out and counted in a warning.
- The autopilot's own solution (EKF2), where logged, -> ``reference.csv`` (``[reference]``,
  ``source = "PX4 EKF2"``): rows at the ``vehicle_local_position`` times with valid horizontal and
  vertical position and velocity; velocity ``vx, vy, vz`` (NED); position from
  ``vehicle_global_position`` (interpolated) or else from ``x, y, z`` about the local frame's
  reference ``ref_lat, ref_lon, ref_alt`` (azimuthal equidistant, as PX4 projects); attitude from
  the ``vehicle_attitude`` quaternion (interpolated). PX4's heights there are MSL; they are moved
  to the ellipsoid by the mean ``alt_ellipsoid - alt`` of the fixes (the geoid height there).
- ``[origin]`` is the first good fix (the first row of ``gps.csv``); ``rate_hz`` is measured
  (``1 / median`` interval); ``first_motion`` is left out (the flight starts with the log).

Clock problems (non-monotonic stamps, dropouts, jitter, rate changes) are reported as described
in `importers.logs`, and kept in ``[source.clock]``.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..._core.errors import DropError
from ..drop import Drop
from .logs import (
    build_flight,
    clock_report,
    finite_rows,
    interp_angles_deg,
    local_to_geodetic,
    monotonic,
    quat_to_euler_deg,
    require_columns,
)

__all__ = ["import_px4", "read_px4_topics"]

TOPICS = (
    "sensor_combined",
    "vehicle_gps_position",
    "sensor_gps",
    "vehicle_attitude",
    "vehicle_local_position",
    "vehicle_global_position",
)
US = 1e-6  # s per us (times are divided by 1e6, which rounds correctly)
GYRO = ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")
ACCEL = ("accelerometer_m_s2[0]", "accelerometer_m_s2[1]", "accelerometer_m_s2[2]")


class _Topic:
    """One topic's rows as read: a DataFrame, the label for messages, the 1-based source rows."""

    def __init__(self, df: pd.DataFrame, label: str):
        self.df = df.reset_index(drop=True)
        self.label = label
        self.rows = np.arange(1, len(df) + 1)

    def take(self, idx) -> _Topic:
        out = _Topic(self.df.iloc[idx], self.label)
        out.rows = self.rows[idx]
        return out


# --------------------------------------------------------------------------------------------
# reading


def read_px4_topics(source: str | os.PathLike) -> tuple[dict[str, _Topic], str, list[str]]:
    """The topics of `TOPICS` present in a ``.ulg`` file or a ``ulog2csv`` folder.

    Returns:
        ``(topics, format, warnings)``: topic -> rows (instance 0, or the lowest logged), the
        format's name, and what the reader noticed (a corrupt ``.ulg`` read up to the damage).

    Raises:
        DropError: not found, unreadable, or corrupt beyond use; the message names the file.
    """
    path = Path(source)
    if path.is_dir():
        return _read_csv_folder(path), "PX4 ulog2csv CSV", []
    if not path.is_file():
        raise DropError(f"PX4 log not found: {str(path)!r} (a .ulg file or a ulog2csv folder)")
    return _read_ulg(path)


def _read_ulg(path: Path) -> tuple[dict[str, _Topic], str, list[str]]:
    from pyulog import ULog

    label = path.name
    if path.stat().st_size == 0:
        raise DropError("empty file (0 bytes): not a ULog", file=label)
    with path.open("rb") as fh:
        magic = fh.read(7)
    if magic != b"ULog\x01\x12\x35":
        raise DropError(
            f"not a ULog file (header {magic[:7]!r}, expected b'ULog\\x01\\x125')", file=label
        )
    sink = io.StringIO()
    try:
        # pyulog prints its parse problems; they are turned into one warning below.
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            ulog = ULog(str(path), message_name_filter_list=list(TOPICS))
    except Exception as e:  # pyulog raises many types on damaged files
        raise DropError(f"cannot read the ULog: {type(e).__name__}: {e}", file=label) from None
    warnings = []
    if getattr(ulog, "file_corruption", False) or sink.getvalue().strip():
        said = " ".join(sink.getvalue().split())[:200]
        warnings.append(
            f"{label}: the ULog is damaged or truncated; the data before the damage are used"
            + (f" (pyulog: {said})" if said else "")
        )
    topics: dict[str, _Topic] = {}
    for d in sorted(ulog.data_list, key=lambda d: d.multi_id):
        if d.name in TOPICS and d.name not in topics:
            try:
                df = pd.DataFrame({k: np.asarray(v) for k, v in d.data.items()})
            except ValueError as e:
                raise DropError(f"topic {d.name}: inconsistent fields ({e})", file=label) from None
            topics[d.name] = _Topic(df, f"{label}:{d.name}")
    return topics, "PX4 ULog", warnings


_CSV_NAME = re.compile(r"^(?P<log>.*)_(?P<topic>{})_(?P<inst>\d+)\.csv$".format("|".join(TOPICS)))


def _read_csv_folder(folder: Path) -> dict[str, _Topic]:
    found: dict[str, list[tuple[int, str, Path]]] = {}
    for p in sorted(folder.iterdir()):
        m = _CSV_NAME.match(p.name)
        if m and p.is_file():
            found.setdefault(m["topic"], []).append((int(m["inst"]), m["log"], p))
    logs = {log for v in found.values() for _, log, _ in v}
    if len(logs) > 1:
        raise DropError(
            f"the folder holds the CSV files of several logs ({', '.join(sorted(logs))}): "
            "give a folder with one log's files",
            file=folder.name,
        )
    topics = {}
    for topic, files in found.items():
        _, _, p = min(files)
        topics[topic] = _Topic(_read_csv(p), p.name)
    return topics


def _read_csv(p: Path) -> pd.DataFrame:
    if p.stat().st_size == 0:
        raise DropError("empty file: no header row", file=p.name)
    try:
        df = pd.read_csv(p, low_memory=False)
    except UnicodeDecodeError as e:
        raise DropError(f"not UTF-8 text ({e.reason})", file=p.name) from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as e:
        raise DropError(f"cannot parse the CSV: {' '.join(str(e).split())}", file=p.name) from None
    df.columns = [str(c).strip() for c in df.columns]
    return df


# --------------------------------------------------------------------------------------------
# mapping


def _numeric(top: _Topic, columns) -> None:
    """Check that the columns are finite numbers (row-exact errors) and make them float64."""
    require_columns(top.df, columns, top.label)
    finite_rows(top.df, columns, top.label, top.rows)
    for c in columns:
        top.df[c] = pd.to_numeric(top.df[c]).to_numpy(np.float64)


def _ordered(top: _Topic, warnings: list[str]) -> _Topic:
    _numeric(top, ["timestamp"])
    t = top.df["timestamp"].to_numpy(np.float64) / 1e6
    keep = monotonic(t, top.label, warnings, top.rows)
    return top.take(keep) if len(keep) < len(t) else top


def _imu(top: _Topic, warnings: list[str], notes: dict[str, Any]):
    top = _ordered(top, warnings)
    _numeric(top, GYRO + ACCEL)
    df = top.df
    t = df["timestamp"].to_numpy(np.float64) / 1e6
    w = df[list(GYRO)].to_numpy(np.float64)
    f = df[list(ACCEL)].to_numpy(np.float64)
    has_dt = "gyro_integral_dt" in df.columns and "accelerometer_integral_dt" in df.columns
    if has_dt:
        _numeric(top, ["gyro_integral_dt", "accelerometer_integral_dt"])
        dtg = df["gyro_integral_dt"].to_numpy(np.float64) / 1e6
        dta = df["accelerometer_integral_dt"].to_numpy(np.float64) / 1e6
        has_dt = bool(np.all(dtg[1:] > 0) and np.all(dta[1:] > 0))
        if not has_dt:
            warnings.append(
                f"{top.label}: integral_dt is zero in some rows; the rates are used "
                "(kind = 'rates')"
            )
    if has_dt:
        out = pd.DataFrame({"t": t})
        for k, c in enumerate(("dthx", "dthy", "dthz")):
            out[c] = w[:, k] * dtg
        for k, c in enumerate(("dvx", "dvy", "dvz")):
            out[c] = f[:, k] * dta
        out["gyro_integral_dt_s"] = dtg
        out["accel_integral_dt_s"] = dta
        step = np.diff(t)
        off = np.flatnonzero(np.abs(dtg[1:] / step - 1.0) > 0.1) + 1
        if len(off):
            warnings.append(
                f"{top.label}: in {len(off)} rows gyro_integral_dt differs from the timestamp "
                f"step by more than 10 % (first at t={t[off[0]]:.6f}: {dtg[off[0]] * 1e3:.3f} ms "
                f"integrated over a {step[off[0] - 1] * 1e3:.3f} ms step); after a dropout the "
                "increment covers only its own integral_dt, the rest of the gap is lost"
            )
        notes["imu_integration"] = (
            "increments = gyro_rad * gyro_integral_dt, accelerometer_m_s2 * "
            "accelerometer_integral_dt (us -> s)"
        )
        kind = "increments"
    else:
        out = pd.DataFrame({"t": t})
        for k, c in enumerate(("gx", "gy", "gz")):
            out[c] = w[:, k]
        for k, c in enumerate(("ax", "ay", "az")):
            out[c] = f[:, k]
        kind = "rates"
    if "accelerometer_timestamp_relative" in df.columns:
        rel = pd.to_numeric(df["accelerometer_timestamp_relative"], errors="coerce").to_numpy()
        rel = rel[np.isfinite(rel) & (np.abs(rel) < 2**31 - 1)]
        if len(rel) and np.max(np.abs(rel)) > 0:
            notes["accelerometer_timestamp_relative_max_us"] = float(np.max(np.abs(rel)))
    return out, kind, top.rows


#: The GPS position fields of each layout of PX4's GPS message, to the contract's units:
#: ``name -> (latitude, longitude, ellipsoidal height, MSL height, scale to deg, scale to m)``.
#: Up to PX4 1.13, integers in 1e-7 deg and mm; from PX4 1.14 (``sensor_gps`` renamed and
#: reworked), float64 degrees and metres.
_GPS_LAYOUTS = {
    "1e-7 deg, mm (PX4 <= 1.13)": ("lat", "lon", "alt_ellipsoid", "alt", 1e-7, 1e-3),
    "deg, m (PX4 >= 1.14)": (
        "latitude_deg", "longitude_deg", "altitude_ellipsoid_m", "altitude_msl_m", 1.0, 1.0,
    ),
}  # fmt: skip


def _gps_layout(df: pd.DataFrame, label: str):
    """The `_GPS_LAYOUTS` entry whose latitude and longitude fields the topic has (the old one
    where both are, as PX4 never logs both); none: the old layout's missing-field error."""
    for name, fields in _GPS_LAYOUTS.items():
        if fields[0] in df.columns and fields[1] in df.columns:
            return name, fields
    require_columns(df, ["lat", "lon"], label)  # raises, naming the first missing field
    raise AssertionError  # pragma: no cover


def _gps(top: _Topic, warnings: list[str], notes: dict[str, Any]):
    top = _ordered(top, warnings)
    df = top.df
    layout, (f_lat, f_lon, f_ell, f_msl, to_deg, to_m) = _gps_layout(df, top.label)
    notes["gps_layout"] = layout
    need = [
        f_lat,
        f_lon,
        "fix_type",
        "vel_n_m_s",
        "vel_e_m_s",
        "vel_d_m_s",
        "eph",
        "s_variance_m_s",
    ]
    require_columns(df, need, top.label)
    num = {c: pd.to_numeric(df[c], errors="coerce").to_numpy(np.float64) for c in df.columns}
    good = num["fix_type"] >= 3
    n_fix = int(good.sum())
    if n_fix == 0:
        raise DropError(
            f"no 3-D fix in {len(df)} rows (fix_type >= 3 needed; found "
            f"{sorted(set(num['fix_type'][np.isfinite(num['fix_type'])].astype(int).tolist()))})",
            file=top.label,
            column="fix_type",
        )
    unit = "mm" if to_m != 1.0 else "m"
    h_ell = num.get(f_ell)
    use_ell = h_ell is not None and np.all(np.isfinite(h_ell[good])) and np.any(h_ell[good] != 0)
    if use_ell:
        h = h_ell * to_m
        notes["gps_height"] = f"{f_ell} ({unit}), WGS84 ellipsoidal"
    else:
        require_columns(df, [f_msl], top.label)
        h = num[f_msl] * to_m
        warnings.append(
            f"{top.label}: no {f_ell}; the heights are {f_msl} (MSL, not ellipsoidal as the "
            "contract says): they differ by the geoid height there (tens of metres)"
        )
        notes["gps_height"] = f"{f_msl} ({unit}), MSL: no {f_ell} logged"
    if f_msl in num and use_ell:
        sep = (h_ell - num[f_msl])[good] * to_m
        sep = sep[np.isfinite(sep)]
        notes["geoid_height_m"] = float(np.mean(sep)) if len(sep) else 0.0
    else:
        notes["geoid_height_m"] = 0.0
    cols = {
        "lat_deg": num[f_lat] * to_deg,
        "lon_deg": num[f_lon] * to_deg,
        "h_m": h,
        "vn": num["vel_n_m_s"],
        "ve": num["vel_e_m_s"],
        "vd": num["vel_d_m_s"],
        "pos_sigma_m": num["eph"],
        "vel_sigma_m_s": num["s_variance_m_s"],
    }
    if "epv" in num:
        cols["pos_sigma_d_m"] = num["epv"]
    finite = np.all([np.isfinite(v) for v in cols.values()], axis=0)
    valid = finite & (num["eph"] > 0) & (num["s_variance_m_s"] > 0)
    if "epv" in num:
        valid &= num["epv"] > 0
    if "vel_ned_valid" in num:
        valid &= num["vel_ned_valid"] == 1
    valid &= (cols["lat_deg"] != 0) | (cols["lon_deg"] != 0)
    keep = np.flatnonzero(good & valid)
    dropped = n_fix - len(keep)
    if len(df) - n_fix:
        warnings.append(f"{top.label}: {len(df) - n_fix} rows without a 3-D fix left out")
    if dropped:
        warnings.append(
            f"{top.label}: {dropped} fixes left out (no valid velocity, a missing value or a "
            "non-positive eph / epv / s_variance_m_s)"
        )
    t = num["timestamp"] / 1e6
    out = pd.DataFrame({"t": t[keep], **{k: v[keep] for k, v in cols.items()}})
    out = out[["t", "lat_deg", "lon_deg", "h_m", "vn", "ve", "vd", *list(cols)[6:]]]
    return out, top.rows[keep]


def _reference(topics: dict[str, _Topic], warnings: list[str], notes: dict[str, Any], geoid_m):
    att, loc = topics.get("vehicle_attitude"), topics.get("vehicle_local_position")
    glob = topics.get("vehicle_global_position")
    if att is None or loc is None:
        missing = [
            n for n, v in (("vehicle_attitude", att), ("vehicle_local_position", loc)) if v is None
        ]
        notes["reference"] = f"not logged ({', '.join(missing)} missing)"
        return None
    att, loc = _ordered(att, warnings), _ordered(loc, warnings)
    _numeric(att, ["q[0]", "q[1]", "q[2]", "q[3]"])
    _numeric(loc, ["x", "y", "z", "vx", "vy", "vz"])
    ld = loc.df
    ok = np.ones(len(ld), bool)
    for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid"):
        if flag in ld.columns:
            ok &= pd.to_numeric(ld[flag], errors="coerce").to_numpy() == 1
    t_loc = ld["timestamp"].to_numpy(np.float64) / 1e6
    t_att = att.df["timestamp"].to_numpy(np.float64) / 1e6
    ok &= (t_loc >= t_att[0]) & (t_loc <= t_att[-1])
    if glob is not None:
        glob = _ordered(glob, warnings)
        _numeric(glob, ["lat", "lon", "alt"])
        t_g = glob.df["timestamp"].to_numpy(np.float64) / 1e6
        ok &= (t_loc >= t_g[0]) & (t_loc <= t_g[-1])
        how = "vehicle_global_position (interpolated)"
    else:
        for c in ("ref_lat", "ref_lon", "ref_alt"):
            if c not in ld.columns:
                notes["reference"] = f"no global position (vehicle_local_position has no {c})"
                return None
        ref = ld[["ref_lat", "ref_lon", "ref_alt"]].apply(pd.to_numeric, errors="coerce")
        glob_ok = (ref["ref_lat"].abs() + ref["ref_lon"].abs() > 0).to_numpy().copy()
        if "xy_global" in ld.columns:
            glob_ok = glob_ok & (pd.to_numeric(ld["xy_global"], errors="coerce").to_numpy() == 1)
        ok &= glob_ok & np.all(np.isfinite(ref.to_numpy()), axis=1)
        how = "vehicle_local_position x, y, z about ref_lat, ref_lon, ref_alt"
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        notes["reference"] = (
            "logged but never valid (no row with valid global position and velocity)"
        )
        warnings.append(
            f"{loc.label}: the autopilot's solution has no row with a valid global position "
            "and velocity; no [reference] table"
        )
        return None
    t = t_loc[idx]
    q = att.df[["q[0]", "q[1]", "q[2]", "q[3]"]].to_numpy(np.float64)
    rpy = interp_angles_deg(t, t_att, quat_to_euler_deg(q))
    if glob is not None:
        gd = glob.df
        lat = np.interp(t, t_g, gd["lat"].to_numpy(np.float64))
        lon = np.interp(t, t_g, gd["lon"].to_numpy(np.float64))
        if "alt_ellipsoid" in gd.columns:
            h = np.interp(t, t_g, pd.to_numeric(gd["alt_ellipsoid"]).to_numpy(np.float64))
        else:
            h = np.interp(t, t_g, gd["alt"].to_numpy(np.float64)) + geoid_m
    else:
        sel = ld.iloc[idx]
        lat = np.empty(len(idx))
        lon = np.empty(len(idx))
        h = np.empty(len(idx))
        refs = sel[["ref_lat", "ref_lon", "ref_alt"]].to_numpy(np.float64)
        for r in np.unique(refs, axis=0):  # one projection per reference (resets change it)
            m = np.all(refs == r, axis=1)
            la, lo, hh = local_to_geodetic(
                sel["x"].to_numpy()[m], sel["y"].to_numpy()[m], sel["z"].to_numpy()[m], *r
            )
            lat[m], lon[m], h[m] = la, lo, hh + geoid_m
    sel = ld.iloc[idx]
    out = pd.DataFrame(
        {
            "t": t,
            "lat_deg": lat,
            "lon_deg": lon,
            "h_m": h,
            "vn": sel["vx"].to_numpy(np.float64),
            "ve": sel["vy"].to_numpy(np.float64),
            "vd": sel["vz"].to_numpy(np.float64),
            "roll_deg": rpy[:, 0],
            "pitch_deg": rpy[:, 1],
            "yaw_deg": rpy[:, 2],
        }
    )
    notes["reference"] = (
        f"PX4 EKF2: velocity from vehicle_local_position, position from {how}, attitude from "
        f"vehicle_attitude (interpolated); MSL heights + {geoid_m:.3f} m (geoid height from the "
        f"fixes); {len(idx)} of {len(ld)} rows valid"
    )
    return out


def import_px4(source: str | os.PathLike, *, name: str | None = None) -> tuple[Drop, list[str]]:
    """Import a PX4 log (``.ulg`` or a ``ulog2csv`` folder) as a flight (see the module docs).

    Args:
        source: the ``.ulg`` file or the folder of CSV files.
        name: the drop's name (default: the log's file / folder stem).

    Returns:
        ``(drop, warnings)``: the validated flight (absolute boot-clock times, s) and the clock and
        data problems found, one line each (each naming the file or topic and the span).

    Raises:
        DropError: the log is unreadable, or lacks ``sensor_combined`` or a 3-D GPS fix; the
            message names the file (and topic, column, row).
    """
    path = Path(source)
    topics, fmt, warnings = read_px4_topics(path)
    receiver = topics.pop("sensor_gps", None)
    if "vehicle_gps_position" not in topics and receiver is not None:
        # the receiver's own messages: what vehicle_gps_position republishes (PX4's GPS
        # blending of several receivers aside)
        topics["vehicle_gps_position"] = receiver
        warnings.append(
            f"{receiver.label}: no vehicle_gps_position in the log; the fixes are the "
            "receiver's own sensor_gps messages"
        )
    for need in ("sensor_combined", "vehicle_gps_position"):
        if need not in topics:
            have = ", ".join(sorted(topics)) or "none of the topics read"
            raise DropError(f"no {need} topic in the log (found: {have})", file=path.name)
    notes: dict[str, Any] = {}
    imu, kind, imu_rows = _imu(topics["sensor_combined"], warnings, notes)
    gps, gps_rows = _gps(topics["vehicle_gps_position"], warnings, notes)
    reference = _reference(topics, warnings, notes, notes.get("geoid_height_m", 0.0))
    if len(imu) < 2:
        raise DropError("fewer than 2 IMU samples", file=topics["sensor_combined"].label)
    t0 = float(imu["t"].iloc[0])
    clock = {}
    for key, df, top in (
        ("sensor_combined", imu, topics["sensor_combined"]),
        ("vehicle_gps_position", gps, topics["vehicle_gps_position"]),
    ):
        clock[key] = clock_report(df["t"].to_numpy(), top.label, warnings, t0)
    source_tbl = {
        "format": fmt,
        "path": str(path.resolve()),
        "clock_unit": "s since the autopilot booted (PX4 timestamp, us)",
        "origin": "the first GPS fix with fix_type >= 3",
        "notes": [f"{k}: {v}" for k, v in notes.items()],
        "warnings": list(warnings),
        "clock": clock,
    }
    labels = {
        "imu": topics["sensor_combined"].label,
        "gps": topics["vehicle_gps_position"].label,
        "reference": "reference (PX4 EKF2)",
    }
    drop = build_flight(
        source=_toml_safe(source_tbl),
        imu=imu,
        imu_kind=kind,
        gps=gps,
        reference=reference,
        reference_source="PX4 EKF2",
        labels=labels,
        rows={"imu": imu_rows, "gps": gps_rows},
        name=name if name is not None else (path.stem if path.is_file() else path.name),
    )
    return drop, warnings


def _toml_safe(x):
    """Drop None values and make numbers plain floats / ints (TOML has no null)."""
    if isinstance(x, dict):
        return {str(k): _toml_safe(v) for k, v in x.items() if v is not None}
    if isinstance(x, list | tuple):
        return [_toml_safe(v) for v in x if v is not None]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return x
