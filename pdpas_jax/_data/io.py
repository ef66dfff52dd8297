"""Reading and writing drop folders (schema ``pdpas-drop/1``) and solution folders.

The contract is ``/work/shared/drop-format.md``; the validation rules and the opt-in repairs are
listed in `_data.validate`. Every write is atomic: files are written to a temporary sibling and
moved into place with ``os.replace``; a drop folder is built in a temporary folder beside the
target and renamed, so a failure never leaves a partial output behind.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import io
import json
import math
import os
import re
import shutil
import tomllib
import uuid
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import tomli_w

from .._core.errors import DropError, DropWarning
from .drop import TRAJECTORY_COLUMNS, Drop, DropSettings
from .validate import TOML, Table, _f, check_table, parse_settings

__all__ = ["load_drop", "write_drop", "write_solution"]

# pandas >= 3 parses floats exactly by default and deprecates the option; older pandas needs it.
_READ_KW: dict[str, Any] = (
    {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
)

_DEFAULT_FILES = {
    "imu": "imu.csv",
    "gps": "gps.csv",
    "bus1553": "bus1553.csv",
    "tilt": "tilt.csv",
    "ktm": "ktm.csv",
    "truth": "truth.csv",
    "reference": "reference.csv",
}
_SETTINGS_FILE_FIELD = {
    "imu": "imu_file",
    "gps": "gps_file",
    "bus1553": "aircraft_file",
    "tilt": "tilt_file",
    "ktm": "ktm_file",
    "truth": "truth_file",
    "reference": "reference_file",
}
_TOML_KEY = {
    "imu": "imu.file",
    "gps": "gps.file",
    "bus1553": "aircraft.file",
    "tilt": "aircraft.tilt",
    "ktm": "truth.ktm",
    "truth": "truth.truth",
    "reference": "reference.file",
}


# --------------------------------------------------------------------------------------------
# reading


def load_drop(path: str | os.PathLike, repair: bool = False, *, allow_gaps: bool = False) -> Drop:
    """Read and validate a drop folder.

    Tables may be CSV (``#`` comment lines allowed before the header) or Parquet: a file named
    ``x.parquet`` in ``drop.toml`` is read as Parquet, and ``x.parquet`` is read when the named
    ``x.csv`` is absent. The clinometer table is ``[aircraft].tilt`` if given, else a ``tilt.csv``
    (or ``tilt.parquet``) present in the folder.

    Args:
        path: the drop folder.
        repair: fix recoverable problems (a few NaN rows, IMU gaps up to 1 s; see
            `_data.validate`) instead of raising; each repair is emitted as a `DropWarning`
            and kept in ``Drop.warnings``.
        allow_gaps: accept IMU gaps (a logger's dropouts, as an importer writes them) as gaps in
            ``t``, neither an error nor filled, for a caller that bridges them itself.

    Returns:
        The `Drop`, every time relative to ``epoch = floor(first IMU time)``. The optional
        ``[reference]`` table (another system's solution) is ``Drop.reference``; a flight
        (``kind = "flight"``) without ``[time] first_motion`` starts at its first IMU sample.

    Raises:
        DropError: the first problem found, naming the file, column (or key) and row.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise DropError(f"drop folder not found: {str(folder)!r}")
    toml_path = folder / TOML
    if not toml_path.is_file():
        raise DropError(f"missing {TOML} in the drop folder {str(folder)!r}", file=TOML)
    raw = _read_toml(toml_path)
    settings = parse_settings(raw)
    if settings.tilt_file is None:
        for cand in ("tilt.csv", "tilt.parquet"):
            if (folder / cand).is_file():
                settings = dataclasses.replace(settings, tilt_file=cand)
                break

    notes: list[str] = []
    tables: dict[str, pd.DataFrame | None] = {}
    for name, fld in _SETTINGS_FILE_FIELD.items():
        file = getattr(settings, fld)
        if file is None:
            tables[name] = None
            continue
        tab = _read_table(folder, name, file)
        tab = check_table(tab, settings, repair=repair, notes=notes, allow_gaps=allow_gaps)
        tables[name] = tab.df

    _check_first_motion(settings.first_motion, tables["imu"]["t"].to_numpy(), settings.imu_file)
    _check_stated_events(settings, tables["imu"]["t"].to_numpy())
    for note in notes:
        warnings.warn(note, DropWarning, stacklevel=2)
    return Drop.from_absolute(settings, path=folder, warnings=tuple(notes), **tables)


def _check_first_motion(first_motion: float | None, t_imu: np.ndarray, imu_file: str) -> None:
    """The stated first motion lies within the IMU record (None: a flight without one)."""
    if first_motion is None or t_imu[0] <= first_motion <= t_imu[-1]:
        return
    if first_motion > t_imu[-1]:
        where = (
            f": {imu_file} ends at t={_f(t_imu[-1])} (row {len(t_imu)}), before {TOML}'s "
            f"time.first_motion {_f(first_motion)} (a log cut short, or the wrong first_motion?)"
        )
    else:
        where = f": {imu_file} starts at t={_f(t_imu[0])}, after {TOML}'s time.first_motion"
    raise DropError(
        f"first_motion {_f(first_motion)} is outside the IMU data "
        f"[{_f(t_imu[0])}, {_f(t_imu[-1])}]{where}",
        file=TOML,
        column="time.first_motion",
    )


def _check_stated_events(settings: DropSettings, t_imu: np.ndarray) -> None:
    """A stated exit or impact must lie within the IMU record (a log that ends early)."""
    for key in ("exit", "impact"):
        value = getattr(settings, key)
        if value is not None and value > t_imu[-1]:
            raise DropError(
                f"the IMU log ends at {_f(t_imu[-1])}, before the stated {key} {_f(value)}",
                file=settings.imu_file,
                column="t",
                row=len(t_imu),
            )


def _read_toml(path: Path) -> dict:
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise DropError(
            f"invalid UTF-8 byte 0x{data[e.start]:02x} (the file must be UTF-8)",
            file=TOML,
            line=line,
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise DropError(
            f"invalid TOML: {e}", file=TOML, line=int(m.group(1)) if m else None
        ) from None


def _resolve(folder: Path, name: str, file: str) -> Path:
    p = folder / file
    if p.is_file():
        return p
    if p.suffix.lower() != ".parquet":
        q = p.with_suffix(".parquet")
        if q.is_file():
            return q
    key = _TOML_KEY[name]
    raise DropError(
        f"file not found (named by {key} in {TOML}; {p.with_suffix('.parquet').name} is "
        "accepted too)",
        file=file,
    )


def _read_table(folder: Path, name: str, file: str) -> Table:
    p = _resolve(folder, name, file)
    label = p.relative_to(folder).as_posix()
    if p.suffix.lower() == ".parquet":
        try:
            df = pd.read_parquet(p)
        except Exception as e:  # pyarrow raises many types for a corrupt file
            raise DropError(f"cannot read Parquet file: {e}", file=label) from None
        return Table.from_frame(name, label, df)
    return _read_csv(p, name, label)


def _is_preamble(line: str) -> bool:
    s = line.strip()
    return not s or s.startswith("#")


def _read_csv(path: Path, name: str, label: str) -> Table:
    """Parse a contract CSV with exact floats, checking encoding and field counts per row.

    Fields are unquoted numbers (the contract's tables are numeric), so a row's field count is its
    number of commas plus one; a header name may be quoted.
    """
    data = path.read_bytes()
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        before = data[: e.start].decode("utf-8").split("\n")[:-1]
        header = next((k for k, ln in enumerate(before) if not _is_preamble(ln)), None)
        row = None if header is None else line - (header + 1)
        raise DropError(
            f"invalid UTF-8 byte 0x{data[e.start]:02x} (the file must be UTF-8 text)",
            file=label,
            row=row or None,
            line=line,
        ) from None
    lines = text.split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    h = next((k for k, ln in enumerate(lines) if not _is_preamble(ln)), None)
    if h is None:
        raise DropError("empty file: no header row", file=label)
    header = [c.strip().strip('"').strip() for c in lines[h].split(",")]
    offset = h + 1  # line = row + offset
    for c in header:
        if not c:
            raise DropError("empty column name in the header", file=label, line=h + 1)
    seen = set()
    for c in header:
        if c in seen:
            raise DropError("duplicate column in the header", file=label, column=c, line=h + 1)
        seen.add(c)
    body = lines[h + 1 :]
    n = len(header)
    for k, ln in enumerate(body):
        count = ln.count(",") + 1
        if count != n or not ln.strip():
            what = "empty line" if not ln.strip() else f"{count} fields, the header has {n}"
            if ln.lstrip().startswith("#"):
                what = "comment lines are allowed only before the header"
            raise DropError(
                f"{what} (truncated or malformed row)", file=label, row=k + 1, line=k + 1 + offset
            )
    if body:
        df = pd.read_csv(
            io.StringIO("\n".join(body)),
            header=None,
            names=header,
            index_col=False,
            skipinitialspace=True,
            # The contract's fields are unquoted numbers: a stray quote is a bad value, not
            # the start of a quoted field spanning lines.
            quoting=csv.QUOTE_NONE,
            **_READ_KW,
        )
    else:
        df = pd.DataFrame({c: np.zeros(0) for c in header})
    return Table.from_frame(name, label, df, line_offset=offset)


# --------------------------------------------------------------------------------------------
# writing


def write_drop(
    path: str | os.PathLike,
    drop: Drop,
    *,
    format: Literal["csv", "parquet"] | None = None,
    overwrite: bool = False,
    validate: bool = True,
    allow_gaps: bool = False,
) -> Path:
    """Write ``drop`` as a contract folder, atomically.

    Times are written absolute (``t + epoch``, a float64 sum: a relative time that is not
    ``t_abs - epoch`` of some float64 ``t_abs`` is rounded to the absolute clock's resolution,
    ~1.2e-10 s at 6e5 s), floats with the shortest repr that round-trips exactly. Optional tables
    are written when present, under the settings' file names or the contract's defaults
    (``bus1553.csv``, ``tilt.csv``, ``ktm.csv``, ``truth.csv``).

    Args:
        path: the folder to create.
        drop: the drop (times relative to ``drop.epoch``).
        format: None: each file's extension as named in the settings decides (``.parquet`` or
            CSV); ``"csv"`` / ``"parquet"``: every table in that format, named ``stem.csv`` /
            ``stem.parquet`` in ``drop.toml``.
        overwrite: replace an existing folder (swapped in only once the new one is complete).
        validate: check the drop with the loader's rules first (``repair=False``), so that what
            is written loads back; False writes whatever is given (tests of malformed folders).
        allow_gaps: validate, but accept IMU gaps (an importer writing a logger's dropouts as
            gaps in ``t``; the folder then loads with ``load_drop(..., allow_gaps=True)``).

    Returns:
        The folder's path.
    """
    target = Path(path)
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target} exists (pass overwrite=True to replace it)")
    names = _output_names(drop, format)
    settings_abs = drop.settings.shifted(drop.epoch)
    raw = _settings_to_raw(
        settings_abs, names, t_imu0=float(drop.to_absolute(drop.imu["t"].iloc[0]))
    )
    if validate:
        checked = parse_settings(raw)
        for name, df in drop.tables().items():
            tab = Table.from_frame(name, names[name], df)
            check_table(tab, checked, repair=False, allow_gaps=allow_gaps)
        t_imu = drop.imu["t"].to_numpy()
        _check_first_motion(drop.settings.first_motion, t_imu, names["imu"])
    files: dict[str, Callable[[Path], None]] = {
        TOML: lambda p: p.write_text(tomli_w.dumps(raw), encoding="utf-8"),
    }
    for name, df in drop.absolute_tables().items():
        files[names[name]] = _table_writer(df)
    target.parent.mkdir(parents=True, exist_ok=True)
    _atomic_folder(target, files, overwrite=overwrite)
    return target


def _output_names(drop: Drop, format) -> dict[str, str]:
    names = {}
    for name in drop.tables():
        file = getattr(drop.settings, _SETTINGS_FILE_FIELD[name]) or _DEFAULT_FILES[name]
        if format is not None:
            file = str(Path(file).with_suffix("." + format).as_posix())
        names[name] = file
    for req in ("imu", "gps"):
        if req not in names:
            raise DropError(f"the drop has no {req} table", file=_DEFAULT_FILES[req])
    return names


def _settings_to_raw(
    s: DropSettings, names: Mapping[str, str], t_imu0: float | None = None
) -> dict:
    """The ``drop.toml`` document of settings ``s`` (absolute times); unknown raw keys are kept.

    A flight whose ``first_motion`` was not stated (absent from ``s.raw``) and is the first IMU
    time ``t_imu0`` is written without it, as it was read.
    """
    first_motion = s.first_motion
    raw_time = s.raw.get("time") if isinstance(s.raw, dict) else None
    stated = isinstance(raw_time, dict) and "first_motion" in raw_time
    if s.kind == "flight" and not stated and first_motion in (None, t_imu0):
        first_motion = None
    target = None
    if s.target is not None:
        tg = s.target
        target = {
            "lat_deg": tg.lat_deg,
            "lon_deg": tg.lon_deg,
            "h_m": tg.h_m,
            "crs": tg.crs,
            "easting_m": tg.easting_m,
            "northing_m": tg.northing_m,
            "radius_m": list(tg.radius_m) if tg.radius_m else None,
        }
    known = {
        "": {
            "schema": s.schema,
            "name": s.name,
            "kind": s.kind if s.kind != "drop" or "kind" in (s.raw or {}) else None,
        },
        "time": {"first_motion": first_motion, "exit": s.exit, "impact": s.impact},
        "origin": dict(s.origin._asdict()),
        "imu": {
            "file": names["imu"],
            "kind": s.imu_kind,
            "rate_hz": s.imu_rate_hz,
            "gyro_arw_deg_rt_h": s.gyro_arw_deg_rt_h,
            "gyro_bias_instability_deg_h": s.gyro_bias_instability_deg_h,
            "accel_vrw_m_s_rt_h": s.accel_vrw_m_s_rt_h,
            "accel_bias_instability_mg": s.accel_bias_instability_mg,
        },
        "gps": {"file": names["gps"], "lever_arm_m": list(s.gps_lever_arm_m)},
        "aircraft": {
            "file": names.get("bus1553"),
            "antenna_to_load_station_m": (
                None if s.antenna_to_load_station_m is None else list(s.antenna_to_load_station_m)
            ),
            # tilt.csv / tilt.parquet is found by its presence; other names need the key.
            "tilt": (
                names.get("tilt")
                if names.get("tilt") not in (None, "tilt.csv", "tilt.parquet")
                else None
            ),
        },
        "stationary": (
            None if s.stationary is None else {"start": s.stationary[0], "end": s.stationary[1]}
        ),
        "truth": {"ktm": names.get("ktm"), "truth": names.get("truth")},
        "target": target,
        "reference": (
            None
            if names.get("reference") is None
            else {"file": names["reference"], "source": s.reference_source}
        ),
    }
    raw = copy.deepcopy(s.raw) if isinstance(s.raw, dict) else {}
    if "aircraft" in raw and isinstance(raw["aircraft"], dict):
        raw["aircraft"].pop("tilt", None)  # re-derived from the tables written
    out: dict[str, Any] = {}
    for key, val in known[""].items():
        if val is not None:
            out[key] = val
    out.update({k: v for k, v in raw.items() if not isinstance(v, dict) and k not in out})
    for table, vals in known.items():
        if table == "":
            continue
        extra = raw.get(table) if isinstance(raw.get(table), dict) else {}
        if vals is None:
            continue
        merged = {k: v for k, v in vals.items() if v is not None}
        merged.update({k: v for k, v in extra.items() if k not in vals})
        if merged:
            out[table] = merged
    for k, v in raw.items():
        if isinstance(v, dict) and k not in known:
            out[k] = v
    return out


def _table_writer(df: pd.DataFrame | _Columns) -> Callable[[Path], None]:
    def write(p: Path) -> None:
        _write_table(df, p)

    return write


class _Columns:
    """A table converted once to Arrow (float NaN as null, as pandas writes them: an empty CSV
    cell, a Parquet null), shared by its Parquet and CSV writers (`write_solution` writes
    both from one conversion). A numeric table's columns go to Arrow without a pandas copy.

    Args:
        df: the table.
        columns: the columns to write, in order (default all).
        t_offset: s added to a ``t`` column (`write_solution`'s epoch).
    """

    def __init__(self, df: pd.DataFrame, columns=None, t_offset: float | None = None) -> None:
        import pyarrow as pa

        columns = list(df.columns) if columns is None else list(columns)
        number = (pd.api.types.is_float_dtype, pd.api.types.is_integer_dtype)
        self.numeric = (
            df.columns.is_unique
            and bool(columns)
            and all(any(f(df[c].dtype) for f in number) for c in columns)
        )
        self._frame = None
        if self.numeric:
            arrays = {str(c): df[c].to_numpy() for c in columns}
            if t_offset is not None and "t" in arrays:
                arrays["t"] = arrays["t"].astype(np.float64) + t_offset
            self.table = pa.table({c: pa.array(v, from_pandas=True) for c, v in arrays.items()})
        else:
            frame = df[columns].reset_index(drop=True).copy()
            if t_offset is not None and "t" in frame.columns:
                frame["t"] = frame["t"].to_numpy(dtype=np.float64) + t_offset
            self.table = pa.Table.from_pandas(frame, preserve_index=False)
            self._frame = frame

    @property
    def frame(self) -> pd.DataFrame:
        """The table as pandas (the CSV writer of a non-numeric table)."""
        if self._frame is None:
            self._frame = self.table.to_pandas()
        return self._frame


def _write_table(df: pd.DataFrame | _Columns, p: Path) -> None:
    cols = df if isinstance(df, _Columns) else _Columns(df)
    if p.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        # No dictionary encoding: a navigation table's floats are all distinct, so building a
        # dictionary per column only to drop it cost 8x the write (and a larger file).
        pq.write_table(cols.table, p, use_dictionary=False)
    elif cols.numeric:
        _write_numeric_csv(cols.table, p)
    else:
        # pandas writes float64 with the shortest repr that round-trips exactly.
        cols.frame.to_csv(p, index=False, lineterminator="\n")


# Temporary entries: ``.pdpas-tmp-<host>-<pid>-<hex>-<name>`` (a folder being built) and
# ``.pdpas-old-<host>-<pid>-<hex>-<name>`` (an earlier output moved aside while the new one is
# renamed into place). <host> is 8 hex digits of a hash of the host name, <pid> the writing
# process, as ``<pid>.<start>`` where the system states the process's start time (Linux:
# /proc/<pid>/stat, clock ticks since boot), so that a process id reused by a later process
# (ids wrap at pid_max, 32768 on many systems) is not taken for the writer. `clean_stale`
# removes those of this host whose process is gone (killed runs), and those of other hosts
# after STALE_OTHER_HOST_S; a live run's entries are never touched.
TMP_PREFIX = ".pdpas-tmp-"
OLD_PREFIX = ".pdpas-old-"
STALE_OTHER_HOST_S = 24 * 3600.0
_TEMP_RE = re.compile(r"^\.pdpas-(tmp|old)-([0-9a-f]{8})-(\d+)(?:\.(\d+))?-[0-9a-f]{8}(?:-|$)")
# Test hook: ``PDPAS_TEST_PAUSE=<point>`` makes the writer stop at that point (after touching
# the file ``PDPAS_TEST_PAUSE_FILE``, if set) and sleep until killed (tests/test_interrupt.py).
PAUSE_ENV, PAUSE_FILE_ENV = "PDPAS_TEST_PAUSE", "PDPAS_TEST_PAUSE_FILE"


def _host_tag() -> str:
    import hashlib
    import socket

    return hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]


def temp_name(kind: Literal["tmp", "old"], name: str) -> str:
    """A temporary entry's name: ``.pdpas-<kind>-<host>-<pid>-<hex>-<name>`` (``TMP_PREFIX``)."""
    pid = os.getpid()
    start = _process_start(pid)
    writer = f"{pid}" if start is None else f"{pid}.{start}"
    return f".pdpas-{kind}-{_host_tag()}-{writer}-{uuid.uuid4().hex[:8]}-{name}"


def pause_point(point: str) -> None:
    """The test hook ``PDPAS_TEST_PAUSE``: a no-op unless the variable names ``point``."""
    if os.environ.get(PAUSE_ENV) != point:
        return
    marker = os.environ.get(PAUSE_FILE_ENV)
    if marker:
        Path(marker).write_text(str(os.getpid()), encoding="utf-8")
    import time

    time.sleep(float(os.environ.get("PDPAS_TEST_PAUSE_S", "120")))


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (field 22 of /proc/<pid>/stat: clock ticks after
    boot), or None where the system does not say (no /proc, the process is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2 :].split()[19]
    except (OSError, ValueError, IndexError):
        return None


def _pid_alive(pid: int, start: str | None = None) -> bool:
    """Whether the process ``pid`` that wrote an entry still runs; with its ``start`` time
    (``temp_name``), a live process of that id which started at another time is a later one."""
    if start is not None:
        now = _process_start(pid)
        if now is not None and now != start:
            return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    try:  # a killed process not yet reaped by its parent (a zombie) is gone too
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2] not in "ZX"
    except (OSError, ValueError, IndexError):
        return True


def stale_entries(folder: Path) -> list[Path]:
    """The temporary entries in ``folder`` left by pdpas runs that are gone (see
    ``TMP_PREFIX``): of this host with a dead process, of other hosts after a day."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    host, now, stale = _host_tag(), None, []
    for e in entries:
        m = _TEMP_RE.match(e.name)
        if not m:
            continue
        if m.group(2) == host:
            pid, start = int(m.group(3)), m.group(4)
            mine = pid == os.getpid() and start in (None, _process_start(pid))
            if not mine and not _pid_alive(pid, start):
                stale.append(Path(e.path))
        else:
            import time

            now = now or time.time()
            try:
                if now - e.stat(follow_symlinks=False).st_mtime > STALE_OTHER_HOST_S:
                    stale.append(Path(e.path))
            except OSError:
                pass
    return stale


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def clean_stale(folder: str | os.PathLike) -> list[Path]:
    """Remove `stale_entries` of ``folder``; returns what was removed."""
    gone = stale_entries(Path(folder))
    for p in gone:
        _remove(p)
    return gone


def _inside(root: Path, name: str) -> Path:
    """``root / name``, refused unless it stays inside ``root`` (a relative name without
    ``..``; the written files' names come from drop.toml, which is data)."""
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts or not rel.parts or "\x00" in name:
        raise DropError(f"refusing to write {name!r}: the name leaves the output folder")
    return root / rel


def swap_in(src: Path, dst: Path) -> None:
    """Move the complete entry ``src`` to ``dst`` (same file system), replacing ``dst``.

    A file is replaced atomically (``os.replace``). A folder ``dst`` that exists is first moved
    aside to a ``.pdpas-old-`` sibling, then ``src`` is renamed to ``dst`` and the old one
    removed: at every instant ``dst`` is the old folder, absent, or the new folder, never a
    mixture (an interrupted swap leaves the ``.pdpas-old-`` entry for `clean_stale`)."""
    if src.is_dir() and not src.is_symlink() and (dst.exists() or dst.is_symlink()):
        old = dst.parent / temp_name("old", dst.name)
        os.replace(dst, old)
        pause_point("swap-aside")
        try:
            os.replace(src, dst)
        except BaseException:
            os.replace(old, dst)
            raise
        _remove(old)
    else:
        os.replace(src, dst)


def _write_numeric_csv(table, p: Path) -> None:
    """A numeric Arrow table (`_Columns`) as CSV through pyarrow (about 10x faster than
    pandas): floats in their shortest exactly round-tripping form, with ``.0`` added to
    integral values (``123456.0``, ``-0.0``, as pandas writes them) so that a reader infers
    float64 again; null (NaN) as empty."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    cols = []
    for col in table.columns:
        if pa.types.is_floating(col.type):
            col = col.combine_chunks()
            text = pc.cast(col, pa.string())
            x = col.to_numpy(zero_copy_only=False)
            integral = np.isfinite(x) & (x == np.trunc(x))  # null reads as NaN: not integral
            if integral.any():
                # only the few integral values are looked at as text (Arrow writes 1.0 as
                # "1" and 1e16 as "1e+16": the first gets ".0", the second stays)
                sub = pc.take(text, pa.array(np.flatnonzero(integral)))
                plain = pc.invert(pc.match_substring_regex(sub, "[.eEn]"))
                sub = pc.if_else(plain, pc.binary_join_element_wise(sub, ".0", ""), sub)
                text = pc.replace_with_mask(text, pa.array(integral), sub)
            col = text
        cols.append(col)
    table = pa.Table.from_arrays(cols, names=table.column_names)
    pacsv.write_csv(
        table, p, pacsv.WriteOptions(quoting_style="none", quoting_header="none", eol="\n")
    )


def _atomic_folder(target: Path, files: Mapping[str, Callable[[Path], None]], *, overwrite: bool):
    """Build ``target`` in a ``.pdpas-tmp-`` sibling and `swap_in` it once complete."""
    clean_stale(target.parent)
    tmp = target.parent / temp_name("tmp", target.name)
    tmp.mkdir()
    try:
        for name, write in files.items():
            p = _inside(tmp, name)
            p.parent.mkdir(parents=True, exist_ok=True)
            write(p)
        pause_point("folder-written")
        if (target.exists() or target.is_symlink()) and not overwrite:
            raise FileExistsError(f"{target} exists (pass overwrite=True to replace it)")
        swap_in(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_solution(
    out_dir: str | os.PathLike,
    trajectory_df: pd.DataFrame,
    summary: Mapping[str, Any],
    *,
    geojson: Mapping[str, Any] | None = None,
    epoch: float = 0.0,
    tables: Mapping[str, pd.DataFrame] | None = None,
) -> Path:
    """Write a solution: ``trajectory.csv``, ``trajectory.parquet``, ``summary.json`` (and
    ``track.geojson``), atomically.

    Every file is first written completely into a temporary folder; only then are they moved into
    ``out_dir`` (created if needed; other files in it are left alone), so an error leaves any
    earlier solution untouched.

    Args:
        out_dir: the output folder.
        trajectory_df: the contract's trajectory columns (`TRAJECTORY_COLUMNS`, then optional
            ``sigma_*`` and any others), one row per IMU sample.
        summary: JSON-serialisable mapping; numpy scalars and arrays, tuples and paths are
            converted, non-finite floats become ``null`` (JSON has no NaN).
        geojson: optional GeoJSON mapping written as ``track.geojson``.
        epoch: s added to ``t`` so that the file is on the drop's absolute clock.
        tables: further tables ``{file name: table}`` (``trajectory_paper.csv`` of
            ``--compare``), written as they are (no epoch added) by the same writers, in the
            same atomic step.

    Returns:
        ``out_dir`` as a Path.
    """
    missing = [c for c in TRAJECTORY_COLUMNS if c not in trajectory_df.columns]
    if missing:
        raise DropError(
            f"missing required trajectory columns: {', '.join(missing)}",
            file="trajectory.csv",
            column=missing[0],
        )
    rest = [c for c in trajectory_df.columns if c not in TRAJECTORY_COLUMNS]
    # one conversion for both files
    table = _Columns(trajectory_df, list(TRAJECTORY_COLUMNS) + rest, t_offset=float(epoch))
    files: dict[str, Callable[[Path], None]] = {
        "trajectory.parquet": _table_writer(table),  # Parquet first: the primary format
        "trajectory.csv": _table_writer(table),
        "summary.json": _json_writer(summary),
    }
    if geojson is not None:
        files["track.geojson"] = _json_writer(geojson)
    for name, df in (tables or {}).items():
        if name in files:
            raise ValueError(f"write_solution: {name} is written by the solution itself")
        files[name] = _table_writer(df)

    out = Path(out_dir)
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        _atomic_folder(out, files, overwrite=False)
        return out
    return replace_files(out, files, prefix=".solution.tmp-")


def replace_files(out: Path, files: dict[str, Callable[[Path], None]], prefix: str = "") -> Path:
    """Write ``{name: write(path)}`` into the existing folder ``out``: every file completely
    into a ``.pdpas-tmp-`` folder inside ``out`` first, then renamed into place one by one
    (each rename atomic), so an error or a kill before the renames leaves the earlier files
    whole. Other files in ``out`` are left alone. ``prefix`` (kept for callers) is appended
    to the temporary folder's name."""
    clean_stale(out)
    tmp = out / temp_name("tmp", prefix.strip(".-") or "files")
    tmp.mkdir()
    try:
        for name, write in files.items():
            write(_inside(tmp, name))
        pause_point("files-written")
        for k, name in enumerate(files):
            os.replace(tmp / name, _inside(out, name))
            if k == 0:
                pause_point("files-renaming")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _json_writer(obj: Any) -> Callable[[Path], None]:
    def write(p: Path) -> None:
        text = json.dumps(_jsonable(obj), indent=2, allow_nan=False)
        p.write_text(text + "\n", encoding="utf-8")

    return write


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if x is None or isinstance(x, str | int | bool):
        return x
    if hasattr(x, "__jax_array__") or type(x).__module__.startswith("jax"):
        return _jsonable(np.asarray(x))
    raise TypeError(f"summary value of type {type(x).__name__} is not JSON-serialisable: {x!r}")
