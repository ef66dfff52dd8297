"""ArduPilot DataFlash logs (``.bin``, read with pymavlink) -> a ``kind = "flight"`` drop.

Mapping (every time is the message's ``TimeUS``, us on the autopilot's boot clock, written as s;
logs before ArduPilot 3.3 have ``TimeMS``, ms, and ``GPS.T`` for the fixes, see `_time_field`;
ArduPilot's body frame is FRD and its navigation frame NED, as the contract's):

- IMU: the delta angles and velocities where the log has them (``IMT``-style fields ``DelAX,
  DelAY, DelAZ`` rad and ``DelVX, DelVY, DelVZ`` m/s: ``kind = "increments"``), else the rates
  of ``IMU`` (``GyrX, GyrY, GyrZ`` rad/s, ``AccX, AccY, AccZ`` m/s^2: ``kind = "rates"``). The first
  IMU (instance ``I = 0``, or the ``IMU`` message of logs that write ``IMU2``, ``IMU3`` apart).
- ``GPS`` (first receiver, ``Status >= 3``: a 3-D fix or better) -> ``gps.csv``: ``Lat, Lng`` deg,
  ``Alt`` (m, MSL; made ellipsoidal with ``GPA.Und``, ArduPilot's "undulation" ``alt_msl -
  alt_ellipsoid``, where logged, else left MSL with a warning), velocity ``Spd`` along the course
  ``GCrs`` (deg) and ``VZ`` (down); the accuracies of the matching ``GPA`` (same ``TimeUS`` within
  50 ms): ``HAcc`` -> ``pos_sigma_m``, ``VAcc`` -> ``pos_sigma_d_m`` (extra), ``SAcc`` ->
  ``vel_sigma_m_s``. Fixes without a positive accuracy are left out (counted in a warning).
- The autopilot's EKF -> ``reference.csv`` (``[reference]``): ``XKF1`` (EKF3) or ``NKF1``
  (EKF2) of the lowest core: ``Roll, Pitch, Yaw`` deg, ``VN, VE, VD``, position ``PN, PE, PD``
  about the EKF origin (``ORGN`` type 0, azimuthal equidistant) or, without ``ORGN``, ``POS``
  interpolated; without EKF messages, ``ATT`` attitude with ``POS`` position and velocity
  differenced from it.
- ``[origin]`` is the first good fix; ``rate_hz`` is measured; ``first_motion`` is left out.

Clock problems are found and reported as in `importers.logs`.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..._core.errors import DropError
from ..drop import Drop
from .common import differenced_velocity
from .logs import (
    build_flight,
    clock_report,
    interp_angles_deg,
    local_to_geodetic,
    monotonic,
)
from .px4 import _toml_safe

__all__ = ["import_ardupilot", "read_dataflash"]

MESSAGES = (
    "IMU", "IMT", "GPS", "GPA", "XKF1", "NKF1", "ORGN", "POS", "ATT", "AHR2",
)  # fmt: skip
DATAFLASH_HEAD = b"\xa3\x95"


def read_dataflash(path: str | os.PathLike) -> tuple[dict[str, pd.DataFrame], list[str]]:
    """The messages of `MESSAGES` in a DataFlash ``.bin`` log, one DataFrame per type.

    Raises:
        DropError: missing, empty, not a DataFlash log, or unreadable; the message names the file.
    """
    from pymavlink import DFReader

    p = Path(path)
    label = p.name
    if not p.is_file():
        raise DropError(f"ArduPilot log not found: {str(p)!r}")
    if p.stat().st_size == 0:
        raise DropError("empty file (0 bytes): not a DataFlash log", file=label)
    with p.open("rb") as fh:
        head = fh.read(2)
    if head != DATAFLASH_HEAD:
        raise DropError(
            f"not a binary DataFlash log (starts with {head!r}, expected {DATAFLASH_HEAD!r})",
            file=label,
        )
    sink = io.StringIO()
    rows: dict[str, list[dict]] = {}
    try:
        with _quiet_fds(sink), contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            r = DFReader.DFReader_binary(str(p), zero_time_base=False)
            while True:
                m = r.recv_match(type=list(MESSAGES))
                if m is None:
                    break
                d = m.to_dict()
                d.pop("mavpackettype", None)
                rows.setdefault(m.get_type(), []).append(d)
    except Exception as e:  # pymavlink raises many types on damaged files
        raise DropError(
            f"cannot read the DataFlash log: {type(e).__name__}: {e}", file=label
        ) from None
    warnings = []
    said = sink.getvalue()
    if said.strip():
        n_bad = said.count("bad header")
        what = f"{n_bad} bad message headers skipped; " if n_bad else ""
        first = " ".join(said.strip().splitlines()[0].split())[:160]
        warnings.append(
            f"{label}: the log is damaged: {what}the messages that could be read are used "
            f"(pymavlink: {first})"
        )
    return {k: pd.DataFrame(v) for k, v in rows.items()}, warnings


@contextlib.contextmanager
def _quiet_fds(sink: io.StringIO):
    """Capture what pymavlink's C indexer prints straight to file descriptors 1 and 2 (one
    ``bad header`` line per damaged byte) into ``sink``, so that the command prints one line."""
    import sys
    import tempfile

    try:
        fds = [sys.__stdout__.fileno(), sys.__stderr__.fileno()]
    except (AttributeError, OSError, ValueError):  # no real descriptors (embedded interpreters)
        yield
        return
    for stream in (sys.__stdout__, sys.__stderr__):
        stream.flush()
    saved = [os.dup(fd) for fd in fds]
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            for fd in fds:
                os.dup2(tmp.fileno(), fd)
            yield
        finally:
            for fd, old in zip(fds, saved, strict=True):
                os.dup2(old, fd)
                os.close(old)
            tmp.seek(0)
            sink.write(tmp.read(100_000).decode("utf-8", "replace"))


def _first_instance(df: pd.DataFrame, field: str = "I") -> pd.DataFrame:
    if field in df.columns:
        return df[df[field] == df[field].min()].reset_index(drop=True)
    return df


def _time_field(df: pd.DataFrame, label: str, gps: bool) -> tuple[str, float]:
    """The boot-clock time field of a message and its unit (s per count). ArduPilot 3.3 and
    later stamp every message with ``TimeUS`` (us); earlier logs with ``TimeMS`` (ms), except
    ``GPS``, whose ``TimeMS`` is the GPS time of week and whose boot time is ``T`` (ms)."""
    if "TimeUS" in df.columns:
        return "TimeUS", 1e-6
    old = "T" if gps else "TimeMS"
    if old in df.columns:
        return old, 1e-3
    raise DropError(f"no TimeUS field (nor {old}, as logs before ArduPilot 3.3 have)",
                    file=label, column="TimeUS")  # fmt: skip


def _timed(
    df: pd.DataFrame, label: str, warnings: list[str], gps: bool = False
) -> tuple[pd.DataFrame, np.ndarray]:
    field, unit = _time_field(df, label, gps)
    t = pd.to_numeric(df[field], errors="coerce").to_numpy(np.float64) * unit
    fin = np.flatnonzero(np.isfinite(t))
    keep = fin[monotonic(t[fin], label, warnings, fin + 1)]
    return df.iloc[keep].reset_index(drop=True), t[keep]


def _values(df: pd.DataFrame, cols, label: str) -> np.ndarray:
    for c in cols:
        if c not in df.columns:
            found = ", ".join(map(str, df.columns))
            raise DropError(f"missing field (found: {found})", file=label, column=c)
    v = df[list(cols)].apply(pd.to_numeric, errors="coerce").to_numpy(np.float64)
    bad = np.argwhere(~np.isfinite(v))
    if len(bad):
        i, j = bad[0]
        raise DropError(f"value {v[i, j]!r} is not finite", file=label, column=cols[j], row=i + 1)
    return v


def _imu(msgs, label, warnings, notes):
    inc_cols = ("DelAX", "DelAY", "DelAZ", "DelVX", "DelVY", "DelVZ")
    imt = msgs.get("IMT")
    if imt is not None and len(imt) >= 2 and all(c in imt.columns for c in inc_cols):
        df, t = _timed(_first_instance(imt), f"{label}:IMT", warnings)
        v = _values(df, inc_cols, f"{label}:IMT")
        names, kind, msg = ("dthx", "dthy", "dthz", "dvx", "dvy", "dvz"), "increments", "IMT"
        notes["imu"] = "IMT delta angles DelA* (rad) and delta velocities DelV* (m/s)"
    else:
        if "IMU" not in msgs:
            have = ", ".join(sorted(msgs)) or "none"
            raise DropError(f"no IMU messages in the log (found: {have})", file=label)
        df, t = _timed(_first_instance(msgs["IMU"]), f"{label}:IMU", warnings)
        v = _values(df, ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"), f"{label}:IMU")
        names, kind, msg = ("gx", "gy", "gz", "ax", "ay", "az"), "rates", "IMU"
        notes["imu"] = "IMU rates GyrX/Y/Z (rad/s) and AccX/Y/Z (m/s^2): no delta angles logged"
    out = pd.DataFrame({"t": t})
    for k, c in enumerate(names):
        out[c] = v[:, k]
    return out, kind, msg


def _gps(msgs, label, warnings, notes):
    if "GPS" not in msgs:
        raise DropError("no GPS messages in the log", file=label)
    lab = f"{label}:GPS"
    df, t = _timed(_first_instance(msgs["GPS"]), lab, warnings, gps=True)
    v = _values(df, ("Status", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ"), lab)
    status, lat, lon, alt, spd, crs, vz = v.T
    good = status >= 3
    if not good.any():
        raise DropError(
            f"no 3-D fix in {len(df)} GPS messages (Status >= 3 needed)", file=lab, column="Status"
        )
    n = len(t)
    hacc = np.full(n, np.nan)
    vacc = np.full(n, np.nan)
    sacc = np.full(n, np.nan)
    und = None
    gpa = msgs.get("GPA")
    if gpa is not None and len(gpa):
        gdf, tg = _timed(_first_instance(gpa), f"{label}:GPA", warnings)
        if len(tg):
            k = np.clip(np.searchsorted(tg, t), 0, len(tg) - 1)
            k0 = np.clip(k - 1, 0, len(tg) - 1)
            k = np.where(np.abs(tg[k0] - t) < np.abs(tg[k] - t), k0, k)
            near = np.abs(tg[k] - t) <= 0.05
            for col, arr in (("HAcc", hacc), ("VAcc", vacc), ("SAcc", sacc)):
                if col in gdf.columns:
                    x = pd.to_numeric(gdf[col], errors="coerce").to_numpy(np.float64)[k]
                    arr[near] = x[near]
            if "Und" in gdf.columns:
                u = pd.to_numeric(gdf["Und"], errors="coerce").to_numpy(np.float64)[k]
                und = np.where(near, u, np.nan)
    else:
        warnings.append(f"{label}: no GPA messages: the fixes have no accuracies")
    if und is not None and np.all(np.isfinite(und[good])):
        h = alt - und  # ArduPilot: undulation = alt_msl - alt_ellipsoid
        notes["gps_height"] = "GPS.Alt - GPA.Und (ellipsoidal)"
        notes["geoid_height_m"] = float(-np.mean(und[good]))
    else:
        h = alt
        warnings.append(
            f"{lab}: no GPA.Und (undulation) logged: the heights are Alt (MSL, not ellipsoidal "
            "as the contract says): they differ by the geoid height there (tens of metres)"
        )
        notes["gps_height"] = "GPS.Alt (MSL): no undulation logged"
        und = np.zeros(n)
    c = np.radians(crs)
    cols = {
        "t": t,
        "lat_deg": lat,
        "lon_deg": lon,
        "h_m": h,
        "vn": spd * np.cos(c),
        "ve": spd * np.sin(c),
        "vd": vz,
    }
    have_acc = np.isfinite(hacc) & (hacc > 0) & np.isfinite(sacc) & (sacc > 0)
    if gpa is not None and len(gpa):
        have_acc &= np.isfinite(vacc) & (vacc > 0)
        cols.update(pos_sigma_m=hacc, vel_sigma_m_s=sacc, pos_sigma_d_m=vacc)
        keep = good & have_acc
    else:
        keep = good
    if (good & ~keep).any():
        warnings.append(
            f"{lab}: {int((good & ~keep).sum())} fixes left out (no matching GPA with positive "
            "HAcc, VAcc, SAcc)"
        )
    if (~good).any():
        warnings.append(f"{lab}: {int((~good).sum())} messages without a 3-D fix left out")
    idx = np.flatnonzero(keep)
    return pd.DataFrame({k: np.asarray(x)[idx] for k, x in cols.items()}), und


def _reference(msgs, label, warnings, notes, geoid_m: float):
    for ekf in ("XKF1", "NKF1"):
        if ekf in msgs and len(msgs[ekf]):
            break
    else:
        ekf = None
    pos = msgs.get("POS")
    if ekf is not None:
        lab = f"{label}:{ekf}"
        df, t = _timed(_first_instance(msgs[ekf], "C"), lab, warnings)
        v = _values(df, ("Roll", "Pitch", "Yaw", "VN", "VE", "VD", "PN", "PE", "PD"), lab)
        rpy = v[:, :3]
        vel = v[:, 3:6]
        orgn = msgs.get("ORGN")
        org = None
        if orgn is not None and "Type" in orgn.columns:
            o = orgn[pd.to_numeric(orgn["Type"], errors="coerce") == 0]
            if len(o):
                org = _values(o.iloc[[-1]], ("Lat", "Lng", "Alt"), f"{label}:ORGN")[0]
        if org is not None:
            lat, lon, h = local_to_geodetic(v[:, 6], v[:, 7], v[:, 8], *org)
            how = f"{ekf} PN/PE/PD about the EKF origin (ORGN type 0)"
        elif pos is not None and len(pos) >= 2:
            pdf, tp = _timed(pos, f"{label}:POS", warnings)
            pv = _values(pdf, ("Lat", "Lng", "Alt"), f"{label}:POS")
            inside = (t >= tp[0]) & (t <= tp[-1])
            t, rpy, vel = t[inside], rpy[inside], vel[inside]
            lat, lon, h = (np.interp(t, tp, pv[:, k]) for k in range(3))
            how = "POS (interpolated)"
        else:
            notes["reference"] = f"{ekf} logged, but no ORGN or POS for its position"
            return None, None
        source = "ArduPilot EKF3" if ekf == "XKF1" else "ArduPilot EKF2"
    else:
        att = msgs.get("ATT")
        if att is None or pos is None or len(pos) < 3 or len(att) < 2:
            notes["reference"] = "not logged (no XKF1/NKF1, nor ATT with POS)"
            return None, None
        pdf, t = _timed(pos, f"{label}:POS", warnings)
        pv = _values(pdf, ("Lat", "Lng", "Alt"), f"{label}:POS")
        adf, ta = _timed(att, f"{label}:ATT", warnings)
        av = _values(adf, ("Roll", "Pitch", "Yaw"), f"{label}:ATT")
        inside = (t >= ta[0]) & (t <= ta[-1])
        t, pv = t[inside], pv[inside]
        lat, lon, h = pv.T
        rpy = interp_angles_deg(t, ta, av)
        vel = differenced_velocity(t, lat, lon, h)
        how = "POS, velocity differenced from it, attitude ATT (interpolated)"
        source = "ArduPilot AHRS"
    if len(t) == 0:
        notes["reference"] = "no row inside the span of its attitude and position messages"
        return None, None
    yaw = (np.asarray(rpy[:, 2]) + 180.0) % 360.0 - 180.0
    out = pd.DataFrame(
        {
            "t": t,
            "lat_deg": lat,
            "lon_deg": lon,
            "h_m": np.asarray(h) + geoid_m,
            "vn": vel[:, 0],
            "ve": vel[:, 1],
            "vd": vel[:, 2],
            "roll_deg": rpy[:, 0],
            "pitch_deg": rpy[:, 1],
            "yaw_deg": yaw,
        }
    )
    notes["reference"] = f"{source}: position from {how}; MSL heights + {geoid_m:.3f} m"
    return out, source


def import_ardupilot(path: str | os.PathLike, *, name: str | None = None) -> tuple[Drop, list[str]]:
    """Import an ArduPilot DataFlash log as a flight (see the module docstring).

    Returns:
        ``(drop, warnings)``: the validated flight (absolute boot-clock times, s) and the clock
        and data problems found, one line each (naming the file, the message and the span).

    Raises:
        DropError: unreadable, or no IMU or no 3-D GPS fix; the message names the file.
    """
    p = Path(path)
    msgs, warnings = read_dataflash(p)
    label = p.name
    notes: dict[str, Any] = {}
    imu, kind, imu_msg = _imu(msgs, label, warnings, notes)
    gps, _ = _gps(msgs, label, warnings, notes)
    geoid = notes.get("geoid_height_m", 0.0)
    reference, ref_source = _reference(msgs, label, warnings, notes, geoid)
    if len(imu) < 2:
        raise DropError(f"fewer than 2 IMU samples ({imu_msg})", file=label)
    t0 = float(imu["t"].iloc[0])
    clock = {
        imu_msg: clock_report(imu["t"].to_numpy(), f"{label}:{imu_msg}", warnings, t0),
        "GPS": clock_report(gps["t"].to_numpy(), f"{label}:GPS", warnings, t0),
    }
    source_tbl = {
        "format": "ArduPilot DataFlash",
        "path": str(p.resolve()),
        "clock_unit": "s since the autopilot booted (TimeUS, or TimeMS / GPS.T before 3.3)",
        "origin": "the first GPS fix with Status >= 3",
        "notes": [f"{k}: {v}" for k, v in notes.items()],
        "warnings": list(warnings),
        "clock": clock,
    }
    drop = build_flight(
        source=_toml_safe(source_tbl),
        imu=imu,
        imu_kind=kind,
        gps=gps,
        reference=reference,
        reference_source=ref_source or "",
        labels={
            "imu": f"{label}:{imu_msg}",
            "gps": f"{label}:GPS",
            "reference": f"{label}:reference",
        },
        name=name if name is not None else p.stem,
    )
    return drop, warnings
