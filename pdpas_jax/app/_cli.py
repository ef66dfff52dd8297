"""The ``pdpas`` command line.

Every user error (a bad drop folder, a bad option) prints one line naming the file, column and
row and exits with status 2; no traceback. Subcommands import their machinery lazily so that
``pdpas --help`` is instant.
"""

import argparse
import contextlib
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence

from .._version import __version__

EXIT_USER_ERROR = 2


class UserError(Exception):
    """An error caused by the command's input, reported in one line with exit status 2."""


def _enable_x64() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)


def _cmd_validate(args: argparse.Namespace) -> int:
    from .._data.io import load_drop

    drop = load_drop(args.drop, repair=args.repair)
    s = drop.settings
    print(f"{args.drop}: schema {s.schema}, drop {s.name!r}, epoch {drop.epoch:.3f} s")
    for name, table in drop.tables().items():
        if table is not None:
            t = table["t"].to_numpy()
            print(f"  {name:8s} {len(table):8d} rows  t = {t[0]:.3f} .. {t[-1]:.3f} s")
    for w in drop.warnings:
        print(f"  repaired: {w}")
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .._sim import simulate_drop

    t0 = time.perf_counter()
    result = simulate_drop(
        scenario=args.scenario,
        imu=args.imu,
        seed=args.seed,
        duration=args.duration,
        rate_hz=args.rate_hz,
        gps_rate_hz=args.gps_rate_hz,
        jamming="random" if args.jamming else None,
        receiver=args.receiver,
    )
    result.write(args.out, overwrite=args.overwrite)
    n = len(result.drop.imu)
    print(
        f"simulated {args.scenario} drop, IMU {args.imu}, seed {args.seed}: {n} IMU samples "
        f"in {time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from ._demo import run_demo

    return run_demo(args)


def _cmd_import_autopilot(args: argparse.Namespace) -> int:
    """``pdpas import px4|ardupilot``: a flight log -> a ``kind = "flight"`` folder; every clock
    and data problem found is printed (one line each) and kept in ``[source]``."""
    from .._data.importers import import_ardupilot, import_px4, write_imported

    t0 = time.perf_counter()
    importer = import_px4 if args.format == "px4" else import_ardupilot
    drop, found = importer(args.source)
    write_imported(args.out, drop, overwrite=args.overwrite, allow_gaps=True)
    for line in found:
        print(f"warning: {line}")
    s = drop.settings
    ref = (
        f"{len(drop.reference)} rows ({s.reference_source})"
        if drop.reference is not None
        else "none"
    )
    print(
        f"imported {args.format} {args.source}: {len(drop.imu)} IMU samples ({s.imu_kind}, "
        f"{s.imu_rate_hz:g} Hz measured), {len(drop.gps)} GPS fixes, reference: {ref}, "
        f"{len(found)} warnings, in {time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from .._data.importers import import_kf_gins, import_navego, parse_outage, write_imported

    if args.format in ("px4", "ardupilot"):
        return _cmd_import_autopilot(args)
    t0 = time.perf_counter()
    try:
        outage = parse_outage(args.gps_outage)
    except ValueError as e:
        raise UserError(f"--gps-outage: {e}") from None
    if args.format == "navego":
        drop = import_navego(args.source, imu=args.imu, gps_outage=outage)
    else:
        drop = import_kf_gins(
            args.source, args.gnss, args.nav, rate_hz=args.rate_hz, gps_outage=outage
        )
    write_imported(args.out, drop, overwrite=args.overwrite)
    withheld = drop.settings.raw.get("gps", {}).get("withheld", [])
    print(
        f"imported {args.format} {args.source}: {len(drop.imu)} IMU samples "
        f"({drop.settings.imu_kind}, {drop.settings.imu_rate_hz:g} Hz), {len(drop.gps)} GPS "
        f"fixes ({len(withheld)} outages withheld), truth: {drop.truth is not None}, "
        f"in {time.perf_counter() - t0:.1f} s -> {args.out}"
    )
    return 0


def _cmd_process(args: argparse.Namespace) -> int:
    from ._pipeline import process_command
    from ._range import check_crs_option

    check_crs_option(args.crs)
    return process_command(args)


def _cmd_replay(args: argparse.Namespace) -> int:
    from ._realtime import replay_command

    if not args.chunk_s > 0:
        raise UserError(f"--chunk-s must be > 0, got {args.chunk_s}")
    return replay_command(args)


def _cmd_campaign(args: argparse.Namespace) -> int:
    from ._campaign import campaign_command, output_workers
    from ._range import check_crs_option

    check_crs_option(args.crs)
    if args.batch_size < 1:
        raise UserError(f"--batch-size must be >= 1, got {args.batch_size}")
    try:
        output_workers(1, 1)  # a bad PDPAS_OUTPUT_WORKERS fails before any drop is loaded
    except ValueError as e:
        raise UserError(str(e)) from None
    return campaign_command(args)


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from ._montecarlo import MonteCarloError, montecarlo_command

    try:
        return montecarlo_command(args)
    except MonteCarloError as e:  # a bad request (n, scenario, preset): one line, exit 2
        raise UserError(str(e)) from None


def _cmd_refit(args: argparse.Namespace) -> int:
    from ._refit import refit_command

    return refit_command(args)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from ._calibrate import calibrate_command

    return calibrate_command(args)


_CRS_HELP = (
    "projected CRS of the easting_m/northing_m columns of the trajectory and the impact point "
    "(default: the UTM zone of the drop's origin)"
)
_CAL_HELP = (
    "the IMU unit's pdpas calibrate file: its scale factors and misalignments are removed, "
    "its turn-on bias and noise become the priors"
)


def _seconds(text: str) -> float:
    """A latency in seconds for ``--gps-latency``: finite, 0 to 2 s."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of seconds: {text!r}") from None
    if not 0.0 <= x <= 2.0:
        raise argparse.ArgumentTypeError(f"must be between 0 and 2 s, got {text}")
    return x


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pdpas",
        description="Payload Derived Position Acquisition System: 6-DoF trajectories of "
        "parachute drops from the payload's IMU and GPS (pdpas-jax).",
    )
    p.add_argument("--version", action="version", version=f"pdpas-jax {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser("demo", help="simulate a drop, process it and print the errors")
    demo.add_argument("--out", default=None, help="folder for the demo's files (default: temp)")
    demo.add_argument("--seed", type=int, default=1)
    demo.set_defaults(func=_cmd_demo)

    sim = sub.add_parser("simulate", help="simulate a parachute drop into a drop folder")
    sim.add_argument("--scenario", choices=["cds", "personnel", "guided"], default="cds")
    sim.add_argument(
        "--imu", default="tactical", help="IMU preset (ideal, tactical, consumer, paper)"
    )
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--duration", choices=["full", "short"], default="full")
    sim.add_argument("--rate-hz", type=float, default=200.0, help="IMU rate, Hz")
    sim.add_argument("--gps-rate-hz", type=float, default=5.0, help="payload GPS rate (1-10 Hz)")
    sim.add_argument("--jamming", action="store_true", help="add a random jamming outage")
    sim.add_argument(
        "--receiver",
        choices=["modern", "legacy"],
        default=None,
        help="payload GPS receiver model (default: the simulator's, see GpsModel)",
    )
    sim.add_argument("--out", required=True, help="drop folder to write")
    sim.add_argument("--overwrite", action="store_true")
    sim.set_defaults(func=_cmd_simulate)

    val = sub.add_parser("validate", help="read and validate a drop folder")
    val.add_argument("drop")
    val.add_argument("--repair", action="store_true", help="repair recoverable problems")
    val.set_defaults(func=_cmd_validate)

    imp = sub.add_parser("import", help="convert another data set or format to a drop folder")
    fmt = imp.add_subparsers(dest="format", metavar="FORMAT", required=True)
    nav = fmt.add_parser("navego", help="the NaveGo synthetic data set (folder of .mat files)")
    nav.add_argument("source", help="folder with ref.mat, imu1.mat, imu2.mat, gnss.mat")
    nav.add_argument("--imu", choices=["imu1", "imu2"], default="imu2")
    kfg = fmt.add_parser("kf-gins", help="KF-GINS text files (IMU increments, GNSS, .nav)")
    kfg.add_argument("source", help="IMU text file (s of week, dtheta x y z, dvel x y z)")
    kfg.add_argument("gnss", help="GNSS text file (7 or 13 columns)")
    kfg.add_argument("--nav", default=None, help=".nav truth file (11 columns)")
    kfg.add_argument("--rate-hz", type=float, default=None, help="IMU rate (default: inferred)")
    for p_fmt in (nav, kfg):
        p_fmt.add_argument("--out", required=True, help="drop folder to write")
        p_fmt.add_argument(
            "--gps-outage",
            default=None,
            metavar="DURATION,PERIOD",
            help="withhold GPS for DURATION s every PERIOD s, the first PERIOD s after the start",
        )
        p_fmt.add_argument("--overwrite", action="store_true")
        p_fmt.set_defaults(func=_cmd_import)
    px4 = fmt.add_parser("px4", help="a PX4 flight log (.ulg, or a folder of ulog2csv CSV files)")
    px4.add_argument("source", help=".ulg file or folder of <log>_<topic>_<instance>.csv files")
    apm = fmt.add_parser("ardupilot", help="an ArduPilot DataFlash log (.bin)")
    apm.add_argument("source", help="DataFlash .bin log")
    for p_fmt in (px4, apm):
        p_fmt.add_argument("--out", required=True, help="drop folder to write (kind = 'flight')")
        p_fmt.add_argument("--overwrite", action="store_true")
        p_fmt.set_defaults(func=_cmd_import)

    proc = sub.add_parser("process", help="reconstruct the trajectory of a drop folder")
    proc.add_argument("drop")
    proc.add_argument("--out", required=True)
    proc.add_argument("--method", choices=["best", "paper", "fit"], default="best")
    proc.add_argument("--compare", action="store_true", help="run all methods, report each")
    proc.add_argument("--repair", action="store_true", help="repair recoverable input problems")
    proc.add_argument("--crs", default=None, metavar="EPSG:NNNN", help=_CRS_HELP)
    proc.add_argument("--calibration", default=None, metavar="UNIT.toml", help=_CAL_HELP)
    proc.add_argument(
        "--gps-latency", type=_seconds, default=None, metavar="S",
        help="a flight's GPS fixes are stamped S seconds after they were measured (0: use the "
        "stamps; default: estimated from the record)",
    )  # fmt: skip
    proc.set_defaults(func=_cmd_process)

    rep = sub.add_parser("replay", help="feed a recorded drop through the real-time estimator")
    rep.add_argument("drop")
    rep.add_argument("--chunk-s", type=float, default=1.0, help="seconds of data per step")
    rep.add_argument("--realtime", action="store_true", help="pace at the recorded rate")
    rep.add_argument("--repair", action="store_true", help="repair recoverable input problems")
    rep.add_argument(
        "--adapt-noise", action="store_true",
        help="raise the receiver's stated position and velocity noise where the innovations "
        "show it too small (as the fixes arrive)",
    )  # fmt: skip
    rep.add_argument(
        "--gps-latency", type=_seconds, default=0.0, metavar="S",
        help="the fixes' latency behind their stamps, s (a flight log's receiver-to-logger "
        "delay): each fix is fused at its measurement time, the filter running S behind the "
        "newest sample, its output predicted forward (default 0: the stamps)",
    )  # fmt: skip
    rep.set_defaults(func=_cmd_replay)

    camp = sub.add_parser(
        "campaign",
        help="process many drop folders as one batch (exit 2 if any drop failed)",
        description="Process many drop folders with the best method, the filter and smoother "
        "batched over all JAX devices (on a CPU: one device per core). Writes OUT/<drop>/ "
        "(as pdpas process) and OUT/campaign.csv, campaign_spread.csv, campaign.html. A drop "
        "that fails is reported and the others go on; the exit code is then 2.",
    )
    camp.add_argument("drops", nargs="+", help="drop folders")
    camp.add_argument("--out", required=True)
    camp.add_argument(  # the default is _campaign.MAX_BATCH (not imported: no JAX to parse)
        "--batch-size", type=int, default=16, help="drops per compiled call (memory bound)"
    )
    camp.add_argument("--repair", action="store_true", help="repair recoverable input problems")
    camp.add_argument("--crs", default=None, metavar="EPSG:NNNN", help=_CRS_HELP)
    camp.add_argument("--calibration", default=None, metavar="UNIT.toml", help=_CAL_HELP)
    camp.add_argument("--fit", action="store_true",
                      help="also the fit method per drop (trajectory_fit.csv, campaign_fit.csv)")
    camp.add_argument(
        "--outputs", choices=("full", "minimal"), default="full",
        help="per-drop outputs: full (as pdpas process) or minimal (the contract's files: "
        "trajectory.csv/.parquet, summary.json, track.kml)",
    )
    camp.set_defaults(func=_cmd_campaign)

    ref = sub.add_parser(
        "refit",
        help="rapid Euler-IC re-fits over chosen windows (roll, pitch, yaw with sigmas)",
        description="Prepare the drop as pdpas process does, then fit the Euler angles and "
        "velocity at the start of every window [t, t+EVERY] for t from T0 to T1 (the drop's "
        "clock) to the window's GPS velocities; prints roll, pitch, yaw with 1-sigma and the "
        "fit time. One compilation serves every window.",
    )
    ref.add_argument("drop")
    ref.add_argument("--window", required=True, metavar="T0:T1", help="window starts, s")
    ref.add_argument("--every", type=float, default=5.0, help="window length and spacing, s")
    ref.add_argument("--json", default=None, metavar="FILE", help="write the fits as JSON")
    ref.add_argument("--plot", default=None, metavar="FILE", help="figure of the fitted angles")
    ref.add_argument(
        "--sensor-errors", choices=("best", "stationary"), default="best",
        help="the IMU's corrections: best (default: the best method is run once and its "
        "smoothed biases, scale factors and misalignments correct every sample) or "
        "stationary (the stationary span's biases alone, as the paper's loop)",
    )  # fmt: skip
    ref.add_argument(
        "--no-chain", action="store_true",
        help="fit every window from the wide prior alone (the paper's loop); default: each "
        "window's prior is the fits before it, carried by the INS (yaw seen in a turn is kept "
        "through straight descent)",
    )  # fmt: skip
    ref.add_argument("--repair", action="store_true", help="repair recoverable input problems")
    ref.set_defaults(func=_cmd_refit)

    cal = sub.add_parser(
        "calibrate",
        help="the error model of one IMU from several of its drops and motionless logs",
        description="Turn-on bias (mean and run-to-run spread), in-run bias instability and "
        "noise (Allan deviation of the motionless spans), scale factors and misalignments "
        "(one vmapped joint fit across the drops), each with its sigma, written to a TOML "
        "file that pdpas process --calibration applies.",
    )
    cal.add_argument("drops", nargs="+", help="drop folders of the same physical IMU")
    cal.add_argument(
        "--stationary", nargs="*", default=[], metavar="LOG",
        help="drop folders of motionless logs (their [stationary] span, or the whole record)",
    )  # fmt: skip
    cal.add_argument("--out", required=True, metavar="UNIT.toml")
    cal.add_argument("--unit", default=None, help="unit name written to the file")
    cal.add_argument("--no-flight-fit", action="store_true", help="skip the joint fit")
    cal.add_argument("--overwrite", action="store_true")
    cal.add_argument("--repair", action="store_true", help="repair recoverable input problems")
    cal.set_defaults(func=_cmd_calibrate)

    mc = sub.add_parser("montecarlo", help="simulate and process N drops, error statistics")
    mc.add_argument("--scenario", choices=["cds", "personnel", "guided"], default="cds")
    mc.add_argument(
        "--imu", default="tactical", help="IMU preset (ideal, tactical, consumer, paper)"
    )
    mc.add_argument("--n", type=int, required=True, help="number of drops")
    mc.add_argument("--seed0", type=int, default=0, help="first seed (drops use seed0..seed0+n-1)")
    mc.add_argument("--duration", choices=["full", "short"], default="short")
    mc.add_argument("--jamming", action="store_true", help="add a random jamming outage")
    mc.add_argument("--out", required=True)
    mc.set_defaults(func=_cmd_montecarlo)
    return p


#: Commands whose figures are drawn in figure workers beside the main process
_FIGURE_WORKER_COMMANDS = ("process", "demo")


def _figures_beside(command: str):
    """`_figure_workers.figure_workers` for the commands that draw a drop's figures (forked
    here, before JAX starts: they import Matplotlib and warm up while the drop is computed);
    a no-op context for the others."""
    if command not in _FIGURE_WORKER_COMMANDS:
        return contextlib.nullcontext()
    from ._figure_workers import default_count, figure_workers

    return figure_workers(default_count())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``pdpas`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    try:
        beside = _figures_beside(args.command)
    except ValueError as e:  # a bad PDPAS_FIGURE_WORKERS
        print(f"pdpas {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    with beside:
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    """`main` after parsing: JAX's set-up, then the command."""
    from .._core.errors import DropError, DropWarning

    if args.command in ("campaign", "montecarlo"):
        from ._campaign import request_cpu_devices

        request_cpu_devices()  # before JAX starts: one CPU device per core
    _enable_x64()
    from ._cache import enable_compilation_cache

    enable_compilation_cache()  # compiled programs persist between runs (PDPAS_CACHE_DIR=off)
    from calibration import set_program_runner

    from ._executables import call as stored_program

    # The fits (stationary calibration, aircraft IC) run from stored executables as the filter
    # does: a warm process neither traces nor lowers them (a plain jitted call with the cache off).
    set_program_runner(stored_program)
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        with warnings.catch_warnings():
            # Repairs are printed by the commands themselves (and kept in summary.json).
            warnings.simplefilter("ignore", DropWarning)
            return func(args)
    except (DropError, UserError, FileExistsError, FileNotFoundError) as e:
        print(f"pdpas {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def console_main() -> None:
    """The ``pdpas`` console script (and ``python -m pdpas_jax.app``): `main`, then the
    process ends without the interpreter's teardown.

    After the command returns, CPython would free every object and module of the process
    (JAX's compiled programs and buffers, pandas, Matplotlib) one by one: measured on a warm
    ``pdpas process`` of a short drop, 1.2 s from `main`'s return to the end of the process
    (0.7 s CPU), against 0.24 s without it. Nothing is lost by skipping it: every output is
    written, closed and moved into place before `main` returns; what the interpreter would
    still do that matters is done here, in its order (other threads joined, as by
    ``threading._shutdown``, which first stops the PNG writer's pool; the ``atexit`` handlers;
    the standard streams flushed). An uncaught error or an ``argparse`` exit goes the usual
    way (traceback, exit status)."""
    code = main()
    import atexit
    import threading

    shutdown = getattr(threading, "_shutdown", None)
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)
    if shutdown is None or run_exitfuncs is None:  # another Python: the usual exit
        sys.exit(code)
    shutdown()
    run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more can be said there
            pass
    os._exit(code if isinstance(code, int) else 1)


if __name__ == "__main__":  # pragma: no cover
    console_main()
