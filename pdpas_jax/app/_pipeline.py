"""Drop processing end to end: from a drop folder to the 6-DoF solution and its evidence.

The chain of the paper's script (Figure 12), every step logged and timed:

1. load and validate the drop;
2. stationary calibration: gyro and accelerometer biases from the ``[stationary]`` span;
3. initial conditions at first motion from the aircraft: 1553 attitude and tilt sensor (with
   the rigging offset), antenna position carried to the load station;
4. the interval of interest, from first motion (time zero of the plots) to the end of the data;
5. events from the IMU: exit, opening shock, impact; GPS acquisition from the fixes;
6. the solution, by one of three methods:

   * ``paper``: the pipeline as published: constant stationary biases, aircraft IC, forward
     INS, and after GPS acquisition an Euler-IC (and velocity) re-fit to the GPS velocities
     every 5 s with a position reset to GPS, the INS re-run forward from each fit;
   * ``best``: a closed-loop error-state Kalman filter blending GPS position and velocity
     (lever arm applied) after acquisition, estimating attitude and both bias triads, followed
     by a Rauch-Tung-Striebel fixed-interval smoother, which carries the information of the
     GPS-covered descent backwards through the outage to exit and first motion: the optimal
     merge of the forward and backward solutions the paper recommends for the span without
     GPS. It also reports the Euler-IC fits every 5 s as diagnostics;
   * ``fit``: one exact-gradient joint fit over the whole drop (``_fit.py``: initial
     conditions, bias splines, scale factors and misalignments, lever arm, station offset),
     the solution its fitted forward mechanization;

7. errors against truth or KTM data per phase, figures, ``report.html``, a GeoJSON track, and
   ``trajectory.csv`` / ``.parquet`` and ``summary.json`` written atomically.

Without a 1553 bus the initial attitude comes from levelling (tilt sensor or the accelerometers
before first motion) and the GPS track; without a stationary span the biases start at zero and
the filter estimates them in flight.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from .._core.earth import geodetic_to_ned
from .._core.imu import SensorErrors
from .._core.rotation import rpy_from_quat
from .._core.state import NavState
from .._data.drop import Drop
from .._data.fixes import imu_from_drop, origin_of
from .._data.gaps import bridge_gaps
from .._data.io import load_drop, write_solution
from .._estimation.events import Events
from .._estimation.noise_id import CONSUMER_MEMS_DEFAULT
from . import _executables
from ._analysis import error_analysis
from ._best import (
    _filter_and_smooth_jit,
    best_args,
    best_inputs,
    run_best,
    run_best_flight,
)
from ._cache import cache_folder
from ._figures import draw_figure_jobs, figure_jobs
from ._fit import run_fit
from ._flight import flight_noise, gap_mask
from ._geojson import track_geojson
from ._initial import InitialConditions, state_record
from ._memory import check_memory
from ._paper import run_paper
from ._paths import OutputSet, retarget_report
from ._prepare import Prepared, bridge_gaps_spans, prepare_drop
from ._range import check_target, range_summary, write_range_outputs
from ._records import ProcessResult, Solution, initial_rpy_deg
from ._report import write_report
from ._sensor_model import noise_spec
from ._steps import StepLog
from ._unit import as_unit, with_unit_noise


@jax.jit
def _frame_geometry(lat, lon, h, q_nb, origin):
    # one compiled program per record length, not ~30 eager operations in every process
    return geodetic_to_ned(lat, lon, h, origin), rpy_from_quat(q_nb)


def trajectory_frame(sol: Solution, drop: Drop) -> pd.DataFrame:
    """The contract's ``trajectory.csv`` columns (times on the drop's clock)."""
    nav = sol.nav
    lat, lon, h = (np.asarray(x) for x in (nav.lat_rad, nav.lon_rad, nav.h_m))
    origin = tuple(np.float64(x) for x in origin_of(drop))
    # a stored executable: a warm process neither traces nor lowers it
    r_t, rpy = _executables.call(
        "frame_geometry", _frame_geometry, lat, lon, h, np.asarray(nav.q_nb), origin
    )
    r_t, rpy = np.asarray(r_t), np.rad2deg(np.asarray(rpy))
    q = np.asarray(nav.q_nb)
    v = np.asarray(nav.v_n)
    df = pd.DataFrame(
        {
            "t": np.asarray(nav.t) + drop.epoch,
            "lat_deg": np.rad2deg(lat),
            "lon_deg": np.rad2deg(lon),
            "h_m": h,
            "n": r_t[:, 0],
            "e": r_t[:, 1],
            "d": r_t[:, 2],
            "vn": v[:, 0],
            "ve": v[:, 1],
            "vd": v[:, 2],
            "roll_deg": rpy[:, 0],
            "pitch_deg": rpy[:, 1],
            "yaw_deg": rpy[:, 2],
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
        }
    )
    for name, values in (sol.sigma or {}).items():
        df[name] = values
    return df


def _relative(df: pd.DataFrame, drop: Drop) -> pd.DataFrame:
    out = df.copy()
    out["t"] = out["t"] - drop.epoch
    return out


def process_drop(
    drop: Drop,
    methods=("best",),
    progress: Callable[[str], None] | None = print,
    log: StepLog | None = None,
    *,
    yaw0_rad: float = 0.0,
    calibration=None,
    gps_latency_s: float | None = None,
) -> ProcessResult:
    """Run the processing chain on a loaded drop (see the module docstring).

    IMU gaps left in the record (``load_drop(..., allow_gaps=True)``, a logger's dropouts) are
    bridged first (:func:`pdpas_jax._data.gaps.bridge_gaps`: up to 10 s, longer ones raise
    DropError); a flight's noise model is filled from its record (:func:`_flight.flight_noise`).
    ``yaw0_rad``: a flight's first heading hypothesis (the result must not depend on it).
    ``calibration``: the drop's IMU unit, a ``UnitCalibration`` or the path of its
    ``pdpas-unit/1`` file (``pdpas process --calibration``; what it changes: ``_unit``).
    ``gps_latency_s``: a flight's GPS fixes' latency behind their stamps, s (``pdpas process
    --gps-latency``; 0 keeps the stamps); None: estimated from the record (``_latency``)."""
    log = log or StepLog(progress)
    unit = as_unit(calibration)
    if unit is not None:
        drop = with_unit_noise(drop, unit)
    drop, gaps = bridge_gaps(drop)
    noise_info = None
    if drop.settings.kind == "flight":
        drop, noise_info = log.run(
            "noise model from the record", flight_noise, drop, imu_from_drop(drop)
        )
    ahead = None
    if (
        "best" in methods and unit is None and not gaps and drop.settings.kind == "drop"
        and cache_folder() is not None  # stored executables in use (the pdpas command)
        and not _executables.prefetched()  # else the last run's filter is queued already
    ):  # fmt: skip
        compile_it = os.environ.get(COMPILE_AHEAD_ENV, "").strip().lower() in (
            "1", "on", "true", "yes",
        )  # fmt: skip
        ahead = partial(_best_ahead, drop, compile_it)
    prep = prepare_drop(drop, log, yaw0_rad=yaw0_rad, calibration=unit, on_events=ahead)
    if gaps or noise_info is not None:
        flight = dict(prep.flight or {})
        if noise_info is not None:
            flight["noise_model"] = noise_info
        prep = prep._replace(gaps=tuple(gaps), flight=flight)
    solutions = {}
    for m in methods:
        if m == "paper":
            solutions[m] = run_paper(drop, prep.imu, prep.ic, prep.errors, prep.events, log)
        elif m == "best" and prep.gaps:
            solutions[m] = run_best_flight(
                drop, prep.imu, prep.ic, prep.errors, prep.bias_sigma, prep.events, log,
                list(prep.gaps), gps_latency_s=gps_latency_s,
            )  # fmt: skip
        elif m == "fit":
            solutions[m] = run_fit(drop, prep, log)
        elif m == "best":
            solutions[m] = run_best(
                drop, prep.imu, prep.ic, prep.errors, prep.bias_sigma, prep.events, log,
                gps_latency_s=gps_latency_s,
            )  # fmt: skip
        else:
            raise ValueError(f"unknown method {m!r}")
    return finish_drop(drop, prep, solutions, log)


# Compiling ahead is opt-in (``PDPAS_COMPILE_AHEAD=1``): measured on the shared 2-core
# machine (load 6-8, two fresh-cache runs each way) it saved no wall time and cost 2-7 s more
# CPU (two XLA compilations at once); it is meant for a first run on a machine with idle cores.
# Loading ahead (a warm run) is always on: it costs no extra CPU.
COMPILE_AHEAD_ENV = "PDPAS_COMPILE_AHEAD"


def _best_ahead(drop: Drop, compile_it: bool, imu, events: Events) -> None:
    """Start preparing the best method's filter and smoother in the background while the
    stationary calibration and the initial conditions run: on a warm run, load its stored
    executable (:func:`_executables.load_ahead`, ~0.4 s of deserializing off the main
    thread); on a first run with ``compile_it``, compile it (their fits compile on one core,
    this on the other). Its inputs' shapes are known once the IMU and the events are, only
    their values wait for the initial conditions. The stand-in initial conditions below have
    the real ones' shapes and dtypes; if they ever differ, the key differs and
    :func:`run_best` loads or compiles as before (the result never depends on this)."""
    # device_put (no eager JAX programs: a warm run pays for this stand-in, too)
    put = jax.device_put
    state = NavState(
        put(np.float64(0.0)), put(np.array([1.0, 0.0, 0.0, 0.0])), put(np.zeros(3)),
        *(put(np.float64(0.0)) for _ in range(3)),
    )  # fmt: skip
    one3 = np.ones(3)
    ic = InitialConditions(state, {"pos_m": one3, "vel_m_s": one3, "att_rad": one3}, "")
    errors = SensorErrors(*(put(np.zeros(3)) for _ in range(4)), put(np.zeros((3, 3))),
                          put(np.zeros((3, 3))))  # fmt: skip
    bias_sigma = (one3, one3)
    try:
        inp = best_inputs(drop, imu, ic, errors, bias_sigma, events)
    except Exception:  # an input problem: run_best reports it, with the real inputs
        return
    args, dec = best_args(inp)  # run_best's first pass, the same program
    for ahead in (_executables.compile_ahead,) * compile_it + (_executables.load_ahead,):
        if ahead("best_filter_and_smooth", _filter_and_smooth_jit, *args, gate=True,
                 decimation=dec):  # fmt: skip
            break


def finish_drop(drop: Drop, prep: Prepared, solutions: dict, log: StepLog) -> ProcessResult:
    """The contract tables, error analysis and summary from the methods' solutions."""
    s = drop.settings
    events, ic = prep.events, prep.ic
    # The solution is reported from the stated first motion on.
    k_fm = int(np.searchsorted(np.asarray(prep.imu.t), s.first_motion))
    frames = {}
    solutions = dict(solutions)
    for m, sol in solutions.items():
        cut = Solution(
            sol.method,
            jax.tree.map(lambda x: x[k_fm:], sol.nav),
            None if sol.sigma is None else {k: v[k_fm:] for k, v in sol.sigma.items()},
            sol.fitted,
            sol.diagnostics,
        )
        solutions[m] = cut
        frames[m] = trajectory_frame(cut, drop)
        if prep.gaps:
            frames[m]["gap"] = gap_mask(drop, np.asarray(cut.nav.t))
    errs = log.run("error analysis against truth / KTM", _error_analysis, drop, frames, events)
    summary = {
        "drop": drop.name,  # drop.toml's name, else the folder's
        "inputs": {
            name: (None if tab is None else len(tab)) for name, tab in drop.tables().items()
        },
        "epoch": drop.epoch,
        "events": {
            k: (None if v is None else (v + drop.epoch if k != "opening_peak_g" else v))
            for k, v in events.as_dict().items()
        },
        "events_relative_to_first_motion_s": {
            k: (None if v is None or k == "opening_peak_g" else v - s.first_motion)
            for k, v in events.as_dict().items()
        },
        "initial_conditions": {
            **state_record(ic, drop.epoch),
            "sigma": ic.sigma,
            # the methods' program for one attitude (one stored executable, not two)
            "rpy_deg": initial_rpy_deg(ic.state.q_nb).tolist(),
        },
        "stationary_calibration": prep.stationary,
        "methods": {
            m: {"fitted": sol.fitted, "diagnostics": sol.diagnostics}
            for m, sol in solutions.items()
        },
        "errors": _json_errors(errs),
        "warnings": list(drop.warnings)
        + [w for sol in solutions.values() for w in sol.diagnostics.get("warnings", ())],
        "steps": log.steps,
    }
    if s.kind == "flight" or prep.gaps:
        summary["kind"] = s.kind
        summary.update(prep.flight or {})
        summary["imu_gaps"] = [
            {
                "t_start": g.t_start + drop.epoch,
                "t_end": g.t_end + drop.epoch,
                "length_s": g.length_s,
                "samples_inserted": g.missing,
                "bridged": not g.small,
                "file": s.imu_file,
            }
            for g in prep.gaps
        ]
    if "noise_model" in summary:
        for sol in solutions.values():
            if "noise_model" in sol.diagnostics:
                sol.diagnostics["noise_model"] = summary["noise_model"]["source"]
    else:
        _, stated = noise_spec(drop)
        summary["noise_model"] = {
            "source": "drop.toml [imu] priors" if stated else "consumer-MEMS default (the "
            "drop states no [imu] noise): " + CONSUMER_MEMS_DEFAULT.note
        }
        for sol in solutions.values():
            if sol.diagnostics.get("noise_model") == "default tactical-MEMS priors":
                sol.diagnostics["noise_model"] = "default consumer-MEMS priors"
    summary.update(range_summary(drop, frames, events, prep.imu))
    return ProcessResult(drop, events, solutions, frames, errs, summary)


def _error_analysis(drop: Drop, frames: dict, events: Events) -> dict:
    """``{method: {reference: error_analysis result}}`` for the truth and KTM tables present."""

    o = drop.settings.origin
    origin = (o.lat_deg, o.lon_deg, o.h_m)
    ev = events.as_dict()
    out = {}
    for m, df in frames.items():
        rel = _relative(df, drop)
        out[m] = {
            kind: error_analysis(rel, table, kind, origin, ev)
            for kind, table in (("truth", drop.truth), ("ktm", drop.ktm))
            if table is not None
        }
    return out


def _json_errors(errors: dict) -> dict:
    """The error analysis without its time series (summary.json)."""
    return {
        m: {ref: {k: v for k, v in res.items() if k != "series"} for ref, res in by_ref.items()}
        for m, by_ref in errors.items()
    }


def write_outputs(
    result: ProcessResult, out_dir: Path, primary: str, log: StepLog, crs: str | None = None
) -> Path:
    """trajectory.csv/.parquet (with easting/northing in ``crs``, default the origin's UTM
    zone), summary.json, track.geojson, track.kml, figures and report.html.

    Written with Python's cyclic garbage collector paused (`collector_paused`)."""

    with collector_paused():
        return _write_outputs(result, out_dir, primary, log, crs)


@contextlib.contextmanager
def collector_paused():
    """Python's cyclic garbage collector off for the block (restored as it was after).

    Drawing a drop's figures allocates ~10^5 short-lived Matplotlib objects: that triggers
    tens of young-generation collections and, every second write or so (at every first write
    of a process, twice), a full collection, which walks every object of the process (JAX,
    pandas, the result: ~0.15 s CPU each; ~0.25 s CPU of a fresh process's first write in
    all). The garbage of one write is a few thousand objects, ~50 MB at most (a 10-minute
    drop's first write), collected as usual after the block."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _write_outputs(result, out_dir, primary, log, crs) -> Path:
    drop = result.drop
    rel = {m: _relative(f, drop) for m, f in result.frames.items()}
    ev = result.events.as_dict()
    geo = track_geojson(rel[primary], ev)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # The figures show errors against the best reference present: truth, else KTM.
    best_ref = {m: by_ref.get("truth") or by_ref.get("ktm") for m, by_ref in result.errors.items()}
    summary = dict(result.summary)
    summary["primary_method"] = primary
    summary["steps"] = log.steps  # the list itself: the steps logged below are in it

    # The figures are drawn in the figure workers where the command forked them
    # (`_figure_workers`), while the range outputs (projected coordinates, track.kml, the
    # plan view) are written here; else here, one after the other.
    jobs = figure_jobs(out_dir, rel, drop, ev, best_ref)
    figures, ranged = log.run(
        "figures and range outputs", draw_figure_jobs, jobs,
        lambda: write_range_outputs(out_dir, result, primary, summary, crs),
    )  # fmt: skip
    frame, summary, range_figures, _ = ranged
    report = write_report(out_dir, summary, [*range_figures, *figures], result.errors)
    summary["report"] = str(report)
    others = {f"trajectory_{m}.csv": f for m, f in result.frames.items() if m != primary}
    write_solution(out_dir, frame, summary, geojson=geo, epoch=0.0, tables=others)
    return report


def process_command(args: argparse.Namespace) -> int:
    """``pdpas process DROP --out OUT [--method best|paper] [--compare]``."""
    check_memory(args.drop, methods=3 if args.compare else 1, what="this drop")
    t0 = time.perf_counter()
    print(f"pdpas process {args.drop}")
    methods = ("paper", "fit", "best") if args.compare else (args.method,)
    calibration = getattr(args, "calibration", None)
    if calibration is not None:
        try:
            cal = (str(Path(calibration).resolve()), Path(calibration).stat().st_size)
        except OSError:
            cal = str(calibration)  # the load reports it
    else:
        cal = None
    # the programs the last run of this drop with these options ran load on the other core
    tag = _executables.drop_tag("process", args.drop, (methods, cal, bool(args.repair)))
    with _executables.remembered(tag):
        result = _process_and_write(args, methods, calibration)
    for sol in result.solutions.values():
        for w in sol.diagnostics.get("warnings", ()):
            print(f"warning: {w}")
    print_error_table(result)
    print(f"done in {time.perf_counter() - t0:.1f} s: {Path(args.out) / 'trajectory.csv'}")
    print(f"report: {Path(args.out) / 'report.html'}")
    return 0


def _process_and_write(args: argparse.Namespace, methods, calibration) -> ProcessResult:
    log = StepLog(print)
    # Gaps are left in the record (allow_gaps) and bridged by process_drop: up to 10 s with a
    # warning, longer ones a DropError; --repair still fills NaN rows.
    drop = log.run(
        "load and validate", load_drop, args.drop, repair=args.repair, allow_gaps=True
    )
    if drop.settings.kind == "drop" and len(bridge_gaps_spans(drop)):
        # a drop keeps today's rule: gaps are an error (or filled up to 1 s with --repair)
        drop = load_drop(args.drop, repair=args.repair)
    check_target(drop)  # a bad [target] fails here, before the processing
    result = process_drop(
        drop, methods, log=log, calibration=calibration,
        gps_latency_s=getattr(args, "gps_latency", None),
    )  # fmt: skip
    primary = args.method if not args.compare else "best"
    out = Path(args.out)
    # All or nothing: every file is written into a staging folder inside OUT and moved into
    # place under OUT's lock at the end (a killed run leaves the previous complete outputs;
    # docs/outputs.md), as the campaign does.
    with OutputSet(out, "process", say=print) as outs:
        write_outputs(result, outs.stage, primary, log, getattr(args, "crs", None))
        retarget_report(outs.stage, out)
        outs.publish(last=("summary.json",))
    return result


def print_error_table(result: ProcessResult) -> None:
    """Error RMS per phase and method, against truth where present, else KTM."""
    lines = []
    for m, by_ref in result.errors.items():
        ref = "truth" if "truth" in by_ref else "ktm" if "ktm" in by_ref else None
        if ref is None:
            continue
        for phase, q in by_ref[ref]["phases"].items():
            vals = [
                (q.get(k) or {}).get("rms")
                for k in ("pos_horiz_m", "pos_vert_m", "vel_norm_m_s", "att_deg")
            ]
            lines.append((m, ref, phase, vals))
    if not lines:
        print("no truth or KTM data: no error table")
        return
    head = ("method", "ref", "phase", "horiz RMS m", "vert RMS m", "vel RMS m/s", "att RMS deg")
    print("\n{:7s} {:5s} {:12s} {:>12s} {:>11s} {:>12s} {:>12s}".format(*head))
    for m, ref, phase, vals in lines:
        cells = [f"{v:12.3f}" if v is not None else f"{'-':>12s}" for v in vals]
        print(f"{m:7s} {ref:5s} {phase:12s} {cells[0]} {cells[1][1:]} {cells[2]} {cells[3]}")
