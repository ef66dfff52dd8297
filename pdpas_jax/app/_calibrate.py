"""``pdpas calibrate``: the error model of one physical IMU from several of its drops and
motionless logs, written to a unit file that ``pdpas process --calibration`` applies.

What is estimated, and from what:

* **scale factors and misalignments** (gyro and accelerometer: 3 scale factors and the 6
  off-diagonal entries of each triad's matrix) from the flight data: one joint fit per
  drop (``calibration.joint_problem`` with ``JointConfig(fit_scale=True,
  fit_misalignment=True)``: initial conditions, bias splines on all six channels, scale
  factors, misalignments, GPS lever arm, antenna-to-load-station offset, GPS position offset;
  the scale-factor and misalignment priors of the drop's datasheet class, ``sensor_prior``),
  all drops padded to one shape and fitted in ONE vmapped call
  (``calibration.fit_joint_batch``); the unit value is the drops' inverse-variance mean with
  the run-to-run scatter folded into its sigma (``calibration.combine_runs``);
* **turn-on bias** per axis: each drop's fitted bias averaged over its flight (the joint fit
  separates the accelerometer bias from tilt and from the scale factor, which a motionless
  span cannot); the unit's mean and its run-to-run spread (1-sigma) over the drops;
* **white noise and bias instability** per axis from the overlapping Allan deviation of every
  motionless span (the drops' ``[stationary]`` spans and the ``--stationary`` logs: their span,
  or the whole record when they state none): white noise is the median over spans, the bias
  instability the floor of the longest span whose curve turns and stands clear of the white
  noise (``span_noise``; NaN when no span is long enough to show it: a few times the bias's
  correlation time; the drops' own few-second spans never are, and the datasheet stays).

The unit file's format and how processing applies it: ``_unit.py``.
"""

from __future__ import annotations

import argparse
import datetime
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import calibration as cal
import pdpas_jax as pj

from .._core.errors import DropError
from .._estimation.allan import FLICKER_FLOOR, allan_deviation, noise_from_allan
from ._initial import RUNIN_WINDOW_S
from ._prepare import prepare_drop
from ._records import SHAPE_BUCKET, pad_imu
from ._sensor_model import sensor_prior
from ._steps import StepLog
from ._unit import UnitCalibration, unit_toml, write_unit

FIX_BUCKET = 256
JOINT_CONFIG = cal.JointConfig(fit_scale=True, fit_misalignment=True)


# ------------------------------------------------------------------ motionless spans

#: standard errors of the Allan estimate by which a floor must stand above the white-noise
#: line to be read as bias instability (``span_noise``)
FLOOR_SIGMAS = 3.0


def span_noise(imu: pj.Imu, t_start=None, t_end=None):
    """``(gyro_white, gyro_bi, accel_white, accel_bi, duration_s)`` of a motionless span: per axis,
    rad/sqrt(s), rad/s, m/s/sqrt(s), m/s^2 (NaN where the span does not show the term).

    A floor counts only where the curve turned up again after it AND stands above the white
    line ``N / sqrt(tau)`` by more than ``FLOOR_SIGMAS`` standard errors of the Allan estimate
    there (relative error ``1 / sqrt(2 (T / tau - 1))`` for a span of ``T`` s). At the minimum
    of white noise plus a rising term the white line is ~0.71 of the deviation; on a span of a
    few seconds the lowest point is the white noise's own scatter (~1: the drops' 2-4 s spans
    read 500-2000 deg/h for a 180 deg/h gyro). Such a reading is no bias instability, and the
    datasheet figure stays."""
    t = np.asarray(imu.t)
    sel = (t >= (-np.inf if t_start is None else t_start)) & (
        t <= (np.inf if t_end is None else t_end)
    )
    if sel.sum() < 100:
        raise ValueError(f"a motionless span needs >= 100 IMU samples, got {int(sel.sum())}")
    dt = float(np.median(np.diff(t[sel])))
    duration = float(t[sel][-1] - t[sel][0])
    out = []
    for x in (np.asarray(imu.dtheta_b)[sel], np.asarray(imu.dv_b)[sel]):
        taus, adev = allan_deviation(x[1:], dt, increments=True)
        white, floor = np.full(3, np.nan), np.full(3, np.nan)
        for j in range(3):
            noise = noise_from_allan(taus, adev[:, j])
            white[j] = noise.white
            tau_f = noise.tau_bias_instability
            white_share = noise.white / math.sqrt(tau_f) / (noise.bias_instability * FLICKER_FLOOR)
            rel_error = 1.0 / math.sqrt(max(2.0 * (duration / tau_f - 1.0), 1e-12))
            if tau_f < 0.6 * taus[-1] and white_share <= 1.0 / (1.0 + FLOOR_SIGMAS * rel_error):
                floor[j] = noise.bias_instability
        out += [white, floor]
    return (*out, duration)


def _stationary_imu(drop: pj.Drop):
    span = drop.settings.stationary
    imu = cal.imu_from_drop(drop)
    if span is None:
        return imu, None, None
    return imu, span[0], span[1]


# ------------------------------------------------------------------ flight fit


def _joint_problem(drop: pj.Drop, prep, length: int, n_fix: int) -> cal.JointProblem:
    """The joint fit of one drop from first motion, padded to ``length`` samples and ``n_fix``
    fixes (the shapes every drop of the batch shares)."""
    s = drop.settings
    if drop.bus1553 is None or not len(drop.bus1553):
        raise DropError(
            "the flight fit needs the aircraft's 1553 data (initial conditions)",
            file=s.aircraft_file or "bus1553.csv",
        )
    t_fm = s.first_motion
    # the aircraft antenna from the whole run-in (bus and re-broadcast fixes), as the best and
    # fit methods start: one bus sample is metres off, and the fit's offsets took it
    ic = cal.aircraft_initial_state(drop, t_fm, runin_window_s=RUNIN_WINDOW_S)
    imu = cal.imu_from_drop(drop, t_fm)
    n = int(imu.t.shape[0])
    imu, _ = pad_imu(imu, length=length)
    # The payload's own fixes from GPS acquisition to impact, as the fit method takes them
    # (``_fit.fit_problem``): the rows just after exit can still be the aircraft's
    # re-broadcast antenna, tens of metres away, and after impact the shock has saturated
    # the accelerometers; a least-squares fit rejects neither, and the scale factors took both.
    ev = prep.events
    if ev.gps_acquired is not None:
        t_from, after = float(ev.gps_acquired), False
    else:
        t_from, after = (ev.exit if ev.exit is not None else t_fm) + 0.5, True
    t_end = float(np.asarray(imu.t)[n - 1]) if ev.impact is None else float(ev.impact)
    fixes = cal.fixes_from_drop(drop, t_from, t_end, after=after, size=n_fix)
    g0 = np.asarray(prep.errors.gyro_bias, np.float64)
    a0 = np.asarray(prep.errors.accel_bias, np.float64)
    # The scale-factor and misalignment priors of the drop's datasheet class (what the best
    # and fit methods assume): the flat 3 % / 30 mrad this used before, looser than any class,
    # let a drop's fit put its unmodelled bias wander into them, and the unit's mean over a few
    # drops then missed the truth by more than the unit's own errors (calibration_study: paper
    # gyro x 1.5 %, accel x 3.2 % off, true sigma 1 %), so applying it made drops worse.
    prior = sensor_prior(drop)
    spec = cal.PriorSpec.from_settings(
        s,
        rpy_sigma_deg=tuple(np.rad2deg(np.asarray(ic.rpy_sigma))),
        v_sigma_m_s=(0.3, 0.3, 0.3),
        anchor_sigma_m=(1.0, 0.5, 0.5),
        lever_arm_sigma_m=(0.1, 0.1, 0.1),
        gyro_level=tuple(g0),
        accel_level=tuple(a0),
        gyro_scale_sigma=float(prior.gyro_scale),
        accel_scale_sigma=float(prior.accel_scale),
        gyro_misalign_sigma_rad=float(prior.gyro_misalign_rad),
        accel_misalign_sigma_rad=float(prior.accel_misalign_rad),
    )
    return cal.joint_problem(
        ic.state, imu, fixes, origin=cal.origin_of(drop), knot_spacing_s=10.0, priors=spec,
        aircraft=ic,
    ), n  # fmt: skip


def flight_fit(drops, preps, log: StepLog):
    """One vmapped joint fit over all drops; returns the per-drop estimates (NumPy)."""
    lengths = []
    n_fixes = []
    for d in drops:
        t = d.imu["t"].to_numpy()
        lengths.append(int(np.sum(t >= d.settings.first_motion)))
        n_fixes.append(len(d.gps))
    length = int(math.ceil(max(lengths) / SHAPE_BUCKET) * SHAPE_BUCKET)
    n_fix = int(math.ceil(max(n_fixes) / FIX_BUCKET) * FIX_BUCKET)
    built = [_joint_problem(d, p, length, n_fix) for d, p in zip(drops, preps, strict=True)]
    problems = jax.tree.map(lambda *x: jnp.stack(x), *[b[0] for b in built])
    n_real = [b[1] for b in built]
    t0 = time.perf_counter()
    fit = log.run(f"joint fit of {len(drops)} drops (one vmapped call)", cal.fit_joint_batch,
                  problems, JOINT_CONFIG)  # fmt: skip
    seconds = time.perf_counter() - t0
    gb = np.asarray(fit.errors.gyro_bias)
    ab = np.asarray(fit.errors.accel_bias)
    mean_g = np.stack([gb[i, :n].mean(0) for i, n in enumerate(n_real)])
    mean_a = np.stack([ab[i, :n].mean(0) for i, n in enumerate(n_real)])
    return {
        "gyro_scale": np.asarray(fit.params.gyro_scale),
        "gyro_scale_sigma": np.asarray(fit.sigma.gyro_scale),
        "accel_scale": np.asarray(fit.params.accel_scale),
        "accel_scale_sigma": np.asarray(fit.sigma.accel_scale),
        "gyro_misalign": np.asarray(fit.params.gyro_misalign),  # (drops, 6) OFF_DIAGONAL
        "gyro_misalign_sigma": np.asarray(fit.sigma.gyro_misalign),
        "accel_misalign": np.asarray(fit.params.accel_misalign),
        "accel_misalign_sigma": np.asarray(fit.sigma.accel_misalign),
        "gyro_bias_mean": mean_g,
        "accel_bias_mean": mean_a,
        "converged": np.asarray(fit.converged).tolist(),
        "iterations": np.asarray(fit.iterations).tolist(),
        "rms_velocity_m_s": np.linalg.norm(np.asarray(fit.rms_velocity), axis=-1).tolist(),
        "seconds": seconds,
        "samples": length,
        "fix_slots": n_fix,
    }


def combine_with_prior(values, sigmas, prior_sigma: float) -> cal.Combined:
    """The unit value of a quantity every drop's fit estimated under the same zero-mean prior
    (``prior_sigma``): each drop's data-only estimate (its posterior with the prior removed in
    information form: ``1/s_d^2 = 1/s^2 - 1/p^2``, ``x_d = x s_d^2 / s^2``) combined by
    ``calibration.combine_runs``, and the prior then counted once.

    ``combine_runs`` on the posteriors themselves counts the prior once per drop: R drops that
    learnt nothing about a scale factor (posterior sigma ~ prior, the paper-grade flight fits:
    ``experiments/calibration_study.py``) gave a unit value with sigma prior / sqrt(R) whose
    mean was the drops' noise, and applying it made the unit's other drops worse. A drop
    whose posterior is no tighter than the prior carries (almost) no weight."""
    x = np.asarray(values, np.float64)
    s = np.asarray(sigmas, np.float64)
    p2 = float(prior_sigma) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        info = np.maximum(1.0 / s**2 - 1.0 / p2, 1e-6 / p2)
        c = cal.combine_runs(x / s**2 / info, 1.0 / np.sqrt(info))
        info_c = 1.0 / c.sigma**2 + 1.0 / p2
        mean = np.where(np.isfinite(c.mean), c.mean / c.sigma**2 / info_c, 0.0)
    return c._replace(mean=mean, sigma=1.0 / np.sqrt(info_c))


def calibrate_unit(
    drops, stationary_logs=(), *, unit: str = "", flight: bool = True, log: StepLog | None = None
) -> UnitCalibration:
    """The error model of one IMU from its flight drops and motionless logs (module docstring).

    Args:
        drops: loaded flight drops of the unit (at least one; two for a run-to-run spread).
        stationary_logs: loaded drops/logs whose ``[stationary]`` span (or whole record) is
            motionless.
        unit: a name for the file.
        flight: run the joint fit (scale factors, flight turn-on biases).
        log: step log (default silent).

    Raises:
        DropError: no drop, a drop without aircraft data (flight fit), no motionless span.
    """
    log = log or StepLog(None)
    drops = list(drops)
    if not drops:
        raise DropError("pdpas calibrate needs at least one flight drop")
    preps = [prepare_drop(d, log) for d in drops]
    spans = []
    for d in [*drops, *stationary_logs]:
        imu, a, b = _stationary_imu(d)
        try:
            spans.append(span_noise(imu, a, b))
        except ValueError as e:
            raise DropError(f"{d.settings.name}: motionless span: {e}") from None
    gw, gbi, aw, abi, dur = (np.array(x) for x in zip(*spans, strict=True))
    longest = np.argsort(-dur)

    def floor(x):
        for i in longest:
            if np.all(np.isfinite(x[i])):
                return x[i]
        return np.full(3, np.nan)

    nan3 = np.full(3, np.nan)
    if flight:
        ff = flight_fit(drops, preps, log)
        pr = sensor_prior(drops[0])
        sg = combine_with_prior(ff["gyro_scale"], ff["gyro_scale_sigma"], pr.gyro_scale)
        sa = combine_with_prior(ff["accel_scale"], ff["accel_scale_sigma"], pr.accel_scale)
        mg = combine_with_prior(ff["gyro_misalign"], ff["gyro_misalign_sigma"],
                                pr.gyro_misalign_rad)  # fmt: skip
        ma = combine_with_prior(ff["accel_misalign"], ff["accel_misalign_sigma"],
                                pr.accel_misalign_rad)  # fmt: skip
        mis = {
            "gyro_misalign": _matrix(mg.mean),
            "gyro_misalign_sigma": _matrix(mg.sigma),
            "accel_misalign": _matrix(ma.mean),
            "accel_misalign_sigma": _matrix(ma.sigma),
        }
        tg = cal.combine_runs(ff["gyro_bias_mean"])
        ta = cal.combine_runs(ff["accel_bias_mean"])
        fit_info = {k: v for k, v in ff.items() if not isinstance(v, np.ndarray)}
        fit_info["drops"] = len(drops)
    else:
        g = np.stack([np.asarray(p.errors.gyro_bias) for p in preps])
        tg = cal.combine_runs(g)
        ta = cal.Combined(nan3, nan3, nan3, 0)
        sg = sa = cal.Combined(nan3, nan3, nan3, 0)
        fit_info = {"drops": 0}
        mis = {}
    return UnitCalibration(
        unit=unit,
        drops=[d.settings.name for d in drops],
        stationary_logs=[d.settings.name for d in stationary_logs],
        gyro_turn_on=tg.mean,
        gyro_turn_on_sigma=tg.sigma,
        gyro_turn_on_spread=tg.spread,
        accel_turn_on=ta.mean,
        accel_turn_on_sigma=ta.sigma,
        accel_turn_on_spread=ta.spread,
        gyro_white=np.nanmedian(gw, axis=0),
        gyro_bias_instability=floor(gbi),
        accel_white=np.nanmedian(aw, axis=0),
        accel_bias_instability=floor(abi),
        gyro_scale=sg.mean,
        gyro_scale_sigma=sg.sigma,
        accel_scale=sa.mean,
        accel_scale_sigma=sa.sigma,
        fit=fit_info,
        created=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        **mis,
    )


def _matrix(m6) -> np.ndarray:
    """(6,) off-diagonal entries (``calibration.OFF_DIAGONAL``) -> (3, 3), zero diagonal."""
    out = np.zeros((3, 3))
    for k, (i, j) in enumerate(cal.OFF_DIAGONAL):
        out[i, j] = m6[k]
    return out


# ------------------------------------------------------------------ command


def calibrate_command(args: argparse.Namespace) -> int:
    """``pdpas calibrate DROP... [--stationary LOG...] --out UNIT.toml``."""
    t0 = time.perf_counter()
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} exists (use --overwrite)")
    from ._progress import Progress

    log = StepLog(print)
    folders = [*args.drops, *args.stationary]
    bar = Progress(len(folders), "drop folders loaded")
    loaded = []
    for p in folders:
        loaded.append(log.run(f"load {p}", pj.load_drop, p, repair=args.repair))
        bar()
    drops, logs = loaded[: len(args.drops)], loaded[len(args.drops) :]
    unit = calibrate_unit(drops, logs, unit=args.unit or out.stem, flight=not args.no_flight_fit,
                          log=log)  # fmt: skip
    write_unit(unit, out, overwrite=args.overwrite)
    print(unit_toml(unit))
    print(f"wrote {out} in {time.perf_counter() - t0:.1f} s")
    return 0
