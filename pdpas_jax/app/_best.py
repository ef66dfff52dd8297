"""The best method: a multi-rate error-state EKF with scale-factor and misalignment states
blending GPS after exit, then the modified Bryson-Frazier fixed-interval smoother, with the
gate-lifting recovery; its noise model and priors from drop.toml's datasheet figures. IMU rows
clipped at the sensor's range before impact add their lost angle as process noise and are
relinearised about it (``_saturation``; a campaign runs such a drop on its own, as here)."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._core.compile import COMPILER_OPTIONS
from .._core.imu import SensorErrors
from .._core.state import Imu, NavState
from .._data.drop import Drop
from .._data.fixes import fixes_from_drop
from .._estimation.events import Events
from .._estimation.multirate import EXTENDED_STATE, max_decimation, mr_filter, mr_smooth
from .._estimation.noise import (
    SensorPrior,
    extended_initial_covariance,
    initial_covariance,
)
from .._estimation.noise_id import measurement_noise_scale
from .._estimation.step import DEFAULT_GATE_PROBABILITY
from . import _executables
from ._flight import gap_growth, gap_process_noise, process_noise_scale, scale_noise
from ._initial import InitialConditions, runin_start, state_record
from ._latency import correct_latency
from ._outage import MIN_OUTAGE_S, choose_outage_scale, scaled_noise, start_test
from ._records import FIX_BUCKET, Solution, initial_rpy_deg, pad_imu, trim
from ._saturation import (
    clipping,
    clipping_process_noise,
    relinearised_increments,
    stated_ranges,
)
from ._sensor_model import noise_spec, sensor_prior
from ._steps import StepLog

# The best method's error state: 15 + gyro and accel scale factors + triad misalignments
# (``_estimation/multirate.py``), priors from the datasheet class (``SensorPrior``), the
# covariance propagated every BEST_DECIMATION IMU steps (20 Hz at 200 Hz: measured equal to
# the IMU-rate filter within 1 cm and ~1 % in sigma, experiments/bench_filter.py).
BEST_N_ERROR = 27


BEST_DECIMATION = 10


def _filter_fixes(drop: Drop, t_from: float):
    """The payload's own fixes after ``t_from`` (after exit the receiver no longer sees the
    re-broadcast), padded to a multiple of FIX_BUCKET with non-finite times."""
    return fixes_from_drop(drop, t_from, after=True, bucket=FIX_BUCKET)


def own_fixes_from(events: Events, t_first: float) -> float:
    """The time after which the receiver's fixes are the payload's own antenna's: after the
    outage that follows exit (``events.gps_lost``, the last fix before it) where there is one,
    else 0.5 s after the detected exit (or the record's start ``t_first``).

    Until the load leaves, the receiver tracks the aircraft's re-broadcast antenna (metres from
    the load: the antenna-to-load-station offset), and it loses that signal only as it leaves.
    An exit detected early (a jumper's first steps to the door read as the exit) must not let
    those re-broadcast fixes in as the payload's: measured on personnel seed 2002, 6 such fixes
    pulled the smoothed start 2.3 m (consumer) from a 0.8 m initial condition.

    A loss of lock more than `REBROADCAST_MAX_S` after the detected exit is not the exit's
    (``detect_gps_acquisition`` takes the first gap after exit, which can be a dropout or
    jamming minutes into the descent when the receiver kept lock through exit): the fixes
    before it are the payload's own, and the 0.5 s rule stands."""
    t_from = (events.exit if events.exit is not None else t_first) + 0.5
    if events.gps_lost is not None and events.exit is not None:
        lost = float(events.gps_lost)
        if lost <= events.exit + REBROADCAST_MAX_S:
            t_from = max(t_from, lost)
    return t_from


#: Longest span from the detected exit to the receiver's loss of the aircraft's re-broadcast
#: that is read as the exit's own loss, s: an exit detected early (a jumper's steps to the
#: door, 1.7 s on personnel seed 2002) precedes the real one by seconds, not minutes.
REBROADCAST_MAX_S = 5.0


GATE_FAILURE_FRACTION = 0.5  # above this share of rejected fixes the gate is lifted


def _filter_and_smooth(
    initial,
    cov0,
    imu,
    fixes,
    noise,
    lever,
    errors,
    sensor_rw=None,
    gate=True,
    decimation=BEST_DECIMATION,
    extra=None,
):
    """The best method's multi-rate filter and smoother (the state size follows ``cov0``;
    ``sensor_rw``: ``mr_filter``'s, the scale-factor and misalignment walk of the adapted outage
    model, ``_outage``; ``extra``: ``mr_filter``'s ``process_extra``, for bridged IMU gaps)."""

    forward = mr_filter(
        initial,
        cov0,
        imu,
        fixes,
        noise,
        lever,
        errors=errors,
        sensor_rw=sensor_rw,
        gate_probability=DEFAULT_GATE_PROBABILITY if gate else None,
        decimation=decimation,
        process_extra=extra,
    )
    # The forward pass's per-sample sigmas and update flags are read by no caller (they take
    # fix_updates and nav): left out of the program's outputs, XLA does not compute them
    # (0.1-0.4 CPU s of compilation, 24 fusions). Bit-equal with XLA's default emitters; with
    # COMPILER_OPTIONS' classic ones the fusions around them change the last bits.
    return forward._replace(sigma=None, sigma_rpy=None, updates=None), mr_smooth(forward)


# Jitted once (static: the gate switch and the decimation); called through the stored
# executables of _executables, so a warm process neither traces nor lowers it. Compiled with
# COMPILER_OPTIONS (XLA's classic CPU emitters: about half the compile time, _core/compile.py).
_filter_and_smooth_jit = jax.jit(
    _filter_and_smooth, static_argnames=("gate", "decimation"), compiler_options=COMPILER_OPTIONS
)


def _run_filter(*args, gate=True, decimation=BEST_DECIMATION):
    return _executables.call(
        "best_filter_and_smooth", _filter_and_smooth_jit, *args, gate=gate, decimation=decimation
    )


def _filter_and_smooth_extra(*args, gate=True, decimation=BEST_DECIMATION):
    """:func:`_filter_and_smooth` with its ``extra`` as the last positional argument (the
    stored executables take arrays positionally)."""
    return _filter_and_smooth(*args[:-1], gate=gate, decimation=decimation, extra=args[-1])


_filter_and_smooth_extra_jit = jax.jit(
    _filter_and_smooth_extra, static_argnames=("gate", "decimation"),
    compiler_options=COMPILER_OPTIONS,
)  # fmt: skip


def _run_filter_extra(*args, extra, gate=True, decimation=BEST_DECIMATION):
    """:func:`_run_filter` with extra process noise (``mr_filter``'s ``process_extra``): the
    clipped IMU rows of :mod:`._saturation`; its own stored program, compiled only for drops
    that need it."""
    return _executables.call(
        "best_filter_and_smooth_extra", _filter_and_smooth_extra_jit, *args, extra,
        gate=gate, decimation=decimation,
    )  # fmt: skip


def filter_initial_covariance(ic: InitialConditions, bias_sigma: tuple) -> jax.Array:
    """The filter's (15, 15) initial covariance from the initial conditions' sigmas and the
    (gyro, accel) bias sigmas of :func:`stationary_errors` (shared with the real-time
    estimator)."""
    return initial_covariance(
        pos_sigma_m=jnp.asarray(ic.sigma["pos_m"]),
        vel_sigma_m_s=jnp.asarray(ic.sigma["vel_m_s"]),
        att_sigma_rad=jnp.asarray(ic.sigma["att_rad"]),
        gyro_bias_sigma=jnp.asarray(bias_sigma[0]),
        accel_bias_sigma=jnp.asarray(bias_sigma[1]),
    )


def _cov0(pos, vel, att, gyro_bias, accel_bias, prior_sigmas, n_error):
    P15 = initial_covariance(pos, vel, att, gyro_bias, accel_bias)
    prior = SensorPrior("", *(prior_sigmas[i] for i in range(4)))  # the class name unused
    return extended_initial_covariance(P15, prior, n_error)


_cov0_jit = jax.jit(_cov0, static_argnames=("n_error",))


class BestInputs(NamedTuple):
    """The best method's filter inputs for one drop (padded; see :func:`best_inputs`)."""

    initial: NavState
    cov0: jax.Array  # (n, n), n = BEST_N_ERROR (15 + scale factors + misalignments)
    imu: Imu  # padded to a SHAPE_BUCKET multiple (or a campaign's common length)
    fixes: object  # _filter.GpsFixes, padded with non-finite times
    noise: object  # _filter.NoiseSpec
    lever: jax.Array  # (3,) antenna in the IMU body frame, m
    errors: SensorErrors  # constant sensor errors from the stationary span
    n: int  # real IMU samples (trim outputs with [:n])
    stated: bool  # the noise model came from drop.toml
    start: dict | None = None  # the start the filter took (summary.json diagnostics)
    pos_floor_m: object = None  # (3,) m, NED: the receiver's correlated error (best_solution)


def best_inputs(
    drop: Drop,
    imu: Imu,
    ic: InitialConditions,
    errors: SensorErrors,
    bias_sigma: tuple[np.ndarray, np.ndarray],
    events: Events,
) -> BestInputs:
    """Everything the best method's compiled filter and smoother take, for one drop. The
    start is ``ic`` with the antenna position of the whole run-in where there is one
    (:func:`runin_start`)."""

    ic = runin_start(ic)
    noise, stated = noise_spec(drop)
    lever = np.asarray(drop.settings.gps_lever_arm_m, np.float64)
    prior = sensor_prior(drop)
    sig = [np.asarray(ic.sigma[k], np.float64) for k in ("pos_m", "vel_m_s", "att_rad")]
    sig += [np.asarray(b, np.float64) for b in bias_sigma]
    # one stored program, not ~20 eager operations traced and loaded in every process
    cov0 = _executables.call(
        "best_cov0", _cov0_jit, *sig, np.asarray(prior[1:], np.float64), n_error=BEST_N_ERROR
    )
    fixes = _filter_fixes(drop, own_fixes_from(events, float(np.asarray(imu.t)[0])))
    fixes, pos_floor = receiver_axes(fixes, ic.runin)
    if ic.runin is not None:
        fixes = correlated_fix_noise(fixes, ic.runin.correlated_m)
        pos_floor = np.zeros(3)  # the correlated error is in the filter's R now
    const = errors._replace(
        gyro_bias=jnp.asarray(errors.gyro_bias), accel_bias=jnp.asarray(errors.accel_bias)
    )
    padded, n = pad_imu(imu)
    start = {**state_record(ic, drop.epoch), "pos_sigma_m": list(ic.sigma["pos_m"])}
    if ic.runin is not None:
        r = ic.runin
        start["runin"] = {
            "fixes": r.fixes,
            "span_s": r.span_s,
            "correction_n_m": np.asarray(r.correction_n).tolist(),
            "antenna_sigma_m": np.asarray(r.sigma_n).tolist(),
            "receiver_white_m": np.asarray(r.white_m).tolist(),
            "receiver_correlated_m": np.asarray(r.correlated_m).tolist(),
        }
    if ic.station is not None:
        f = ic.station["fit"]
        start["load_station"] = {
            "offset_m": np.asarray(f.offset_a).tolist(),
            "stated_m": np.asarray(f.prior_a).tolist(),
            "sigma_m": np.sqrt(np.diagonal(f.cov_a)).tolist(),
            "residual_m_s": f.residual_m_s,
            "bus_samples": f.samples,
        }
    return BestInputs(
        ic.state, cov0, padded, fixes, noise, lever, const, n, stated, start, pos_floor
    )


def receiver_axes(fixes, runin):
    """The receiver's stated per-fix sigma (one number, the RMS over the axes) split over
    n, e, d in the shape measured on the run-in (``runin``: :class:`calibration.RunInAntenna`,
    fix minus 1553 bus), and the floor of the reported position sigma: the part of the stated
    sigma above the white level, which is correlated over minutes and which the filter's
    white measurement model averages away (:func:`best_solution`).

    Without a run-in (no bus, a flight) the sigmas stay isotropic and the floor is the median
    stated per-fix sigma (nothing tells its white and correlated parts apart)."""
    t = np.asarray(fixes.t)
    per_fix = np.asarray(fixes.pos_sigma_m)[np.isfinite(t)]
    if runin is None:
        floor = float(np.median(per_fix)) if per_fix.size else 0.0
        return fixes, np.full(3, floor)
    w2 = np.square(np.asarray(runin.white_m, np.float64))
    shape = np.sqrt(w2 / w2.mean())
    sig = np.asarray(fixes.pos_sigma_m, np.float64)
    sig = (sig if sig.ndim == 2 else sig[:, None]) * shape[None, :]
    correlated = np.asarray(runin.correlated_m, np.float64)
    return fixes._replace(pos_sigma_m=jax.device_put(sig)), correlated


# The receiver's correlated error is taken as correlated over this long (a modern receiver:
# ~0.5 m over ~60 s, issue 13; nothing in a drop states it). It matters only where the fixes
# after exit span more than twice this: a shorter span gets no more than one correlated error's
# worth of position information whatever it is (correlated_fix_noise).
RECEIVER_CORRELATION_S = 60.0


def correlated_fix_noise(fixes, correlated_m, correlation_s: float = RECEIVER_CORRELATION_S):
    """The fixes with the receiver's correlated position error (``correlated_m``, (3,) m, n, e,
    d: the stated sigma's part above the white level, :func:`receiver_axes`) in their
    per-fix variance as its white equivalent, so that the filter takes from many fixes no more
    position information than they hold.

    A first-order Gauss-Markov error of variance ``c^2`` and correlation time ``tau`` has the
    zero-frequency density ``2 c^2 tau``: sampled every ``dt`` its white equivalent has the
    per-fix variance ``c^2 2 tau / dt`` (Maybeck 1979, ch. 4.11: a coloured measurement noise
    replaced by the white one of equal low-frequency power). Over a span of ``m`` fixes shorter
    than ``2 tau`` the error hardly changes, so at most ``m`` fixes share one correlated error:
    the multiplier is ``min(m, 2 tau / dt)``, and the mean of the span's fixes is good to the
    correlated error, not to ``white / sqrt(m)``. The stated per-fix sigma already holds one
    ``c^2``; the rest is added."""
    t = np.asarray(fixes.t, np.float64)
    ok = np.isfinite(t)
    m = int(ok.sum())
    if m < 2:
        return fixes
    dt = float(np.median(np.diff(t[ok])))
    mult = min(float(m), 2.0 * correlation_s / max(dt, 1e-3))
    c2 = np.square(np.asarray(correlated_m, np.float64))
    sig = np.asarray(fixes.pos_sigma_m, np.float64)
    sig = sig if sig.ndim == 2 else np.repeat(sig[:, None], 3, axis=1)
    sig = np.sqrt(np.square(sig) + (mult - 1.0) * c2[None, :])
    return fixes._replace(pos_sigma_m=jax.device_put(sig))  # jnp.asarray: a program per shape


def gate_failed(fixes, rejected) -> bool:
    """True when most offered fixes were rejected by the gate (see :func:`run_best`)."""
    rejected = np.asarray(rejected).any(axis=1)
    offered = np.isfinite(np.asarray(fixes.t))
    return bool(offered.any() and rejected[offered].mean() > GATE_FAILURE_FRACTION)


def _passes(
    log: StepLog, label: str, run, args: tuple, dec: int, *, adapt: bool, latency=None, **kw
):
    """The best method's passes of the filter and smoother ``run`` over ``args`` (the
    positional arguments of :func:`_filter_and_smooth`; ``kw``: further ones, e.g. ``extra``).

    Recovery: a coast that drifted further than the covariance admits makes the chi-square
    gate reject every fix after the outage, and the filter never recovers; when most fixes are
    rejected the run is repeated without the gate (and says so in the summary). With ``adapt``,
    the receiver's noise is then scaled by the first pass's normalised innovations
    (:func:`adapt_gps_noise`) and the run repeated with the scaled fixes. Flights (``adapt``)
    first have their fixes' latency estimated and the fixes moved to their measurement times
    (:func:`._latency.correct_latency`; ``latency``, s: a stated one instead, 0 keeps the
    stamps).

    Returns:
        ``(forward, smooth, gate_lifted, noise_info)`` (``noise_info`` None without a re-run).
    """
    fixes0 = args[3]
    forward, smooth = log.run(label, run, *args, decimation=dec, **kw)
    gate_lifted = gate_failed(fixes0, forward.fix_updates.rejected)
    if gate_lifted:
        forward, smooth = log.run(
            "best: EKF + RTS again without the gate", run, *args, gate=False, decimation=dec, **kw
        )
    latency_info = None
    if adapt:  # flights: fixes stamped by the autopilot's log lag their measurement (_latency)

        def again(f):
            return log.run(
                "best: EKF + RTS again, GPS fixes at their measured latency", run, *args[:3], f,
                *args[4:], gate=not gate_lifted, decimation=dec, **kw,
            )  # fmt: skip

        (forward, smooth), fixes0, latency_info = correct_latency(
            (forward, smooth), fixes0, again, args[2], stated=latency
        )
        args = (*args[:3], fixes0, *args[4:])
    fixes, noise_info = adapt_gps_noise(fixes0, forward.fix_updates) if adapt else (None, None)
    if fixes is not None:
        forward, smooth = log.run(
            "best: EKF + RTS again, GPS noise scaled by its innovations",
            run,
            *args[:3],
            fixes,
            *args[4:],
            gate=not gate_lifted,
            decimation=dec,
            **kw,
        )
    if adapt:  # flights: the process noise checked on the record's withheld fixes
        fx = fixes0 if fixes is None else fixes

        def run_pass(f, noise, gate=not gate_lifted):
            a = (*args[:3], f, noise, *args[5:])
            return run(*a, gate=gate, decimation=dec, **kw)

        q, q_info = log.run(
            "best: process noise from withheld fixes", process_noise_scale, run_pass, fx,
            args[4], args[5],
        )
        noise_info = {**(noise_info or {}), "process_noise": q_info, "gps_latency": latency_info}
        if q > 1.0:
            forward, smooth = run_pass(fx, scale_noise(args[4], q), gate=not gate_lifted)
    return forward, smooth, gate_lifted, noise_info


def run_best(
    drop: Drop,
    imu: Imu,
    ic: InitialConditions,
    errors: SensorErrors,
    bias_sigma: tuple[np.ndarray, np.ndarray],
    events: Events,
    log: StepLog,
    *,
    sensor_track: bool = False,
    gps_latency_s: float | None = None,
) -> Solution:
    """Error-state EKF (27 states: scale factors and misalignments too; multi-rate covariance)
    with GPS blending after exit, then the fixed-interval smoother (``sensor_track``: keep the
    smoothed sensor errors of every sample, :func:`best_solution`; ``gps_latency_s``: a
    flight's stated fix latency, None: estimated, see :func:`_passes`)."""
    inp = best_inputs(drop, imu, ic, errors, bias_sigma, events)
    args, dec = best_args(inp)
    # Flights only for now: a campaign's batched drops (_campaign) run one pass, and a drop
    # must give the same solution alone and in a campaign.
    adapt = drop.settings.kind == "flight"
    forward, smooth, gate_lifted, noise_info = _passes(
        log, "best: EKF forward + RTS smoother", _run_filter, args, dec, adapt=adapt,
        latency=gps_latency_s,
    )  # fmt: skip
    run, clip_info = _run_filter, None
    extra = clipped_process_noise(drop, inp, forward, events.impact)
    if extra is not None:  # clipped IMU rows: again, with what they hide as process noise
        extra, clip, clip_info = extra
        run = partial(_run_filter_extra, extra=extra)
        forward, smooth, gate_lifted, noise_info = _passes(
            log, "best: EKF + RTS again, clipped IMU rows as process noise", run, args, dec,
            adapt=adapt, latency=gps_latency_s,
        )  # fmt: skip
        # then about the lost rotation the smoother found, put back on the clipped rows
        first = (inp, args, forward, smooth, gate_lifted, noise_info)
        (inp, args, forward, smooth, gate_lifted, noise_info), clip_info["put_back_deg"] = (
            put_back_clipped(log, clip, first, run, dec, adapt, gps_latency_s)
        )
    fix_updates, outage = forward.fix_updates, None
    if drop.settings.kind == "drop":
        smooth, fix_updates, outage = adapt_outage(
            log, inp, (smooth, fix_updates), gate_lifted, run=run
        )
    sol = best_solution(inp, smooth, fix_updates, gate_lifted, sensor_track=sensor_track)
    if clip_info is not None:
        sol.diagnostics["imu_clipping"] = clip_info
    if noise_info is not None:
        sol.diagnostics["gps_latency"] = noise_info.pop("gps_latency", None)
        sol.diagnostics["gps_noise_scale"] = noise_info
    if outage is not None:
        sol.diagnostics["outage_model"] = outage
    return sol


def best_args(inp: BestInputs) -> tuple[tuple, int]:
    """The positional arguments of :func:`_filter_and_smooth` for a drop's inputs (the sensor
    walk zero: the datasheet model; one program for every pass of :func:`adapt_outage`) and
    the decimation."""
    prior = np.sqrt(np.diagonal(np.asarray(inp.cov0))[15:])
    _, walk0 = scaled_noise(inp.noise, prior, 1.0)
    args = (inp.initial, inp.cov0, inp.imu, inp.fixes, inp.noise, inp.lever, inp.errors, walk0)
    return args, max_decimation(np.asarray(inp.imu.t)[: inp.n], inp.fixes.t, BEST_DECIMATION)


#: Relinearisations about the clip's lost rotation (``_saturation.relinearised_increments``),
#: at most; they stop once the rotation put back is below RELINEARISE_DONE_DEG.
RELINEARISE_PASSES = 5
RELINEARISE_DONE_DEG = 0.1


def put_back_clipped(
    log: StepLog, clip, first: tuple, run, dec: int, adapt: bool, latency=None
):
    """The filter and smoother relinearised about the clipped rows' lost rotation
    (:func:`._saturation.relinearised_increments`): ``first`` and the result are ``(inp, args,
    forward, smooth, gate_lifted, noise_info)``; with the trace of the rotations the smoother
    still saw lost after each pass (deg per event).

    Gauss-Newton steps on the lost rotation, each a pass on the corrected increments; the
    pass whose smoother still sees the least rotation lost is kept: a step that leaves more
    than the one before it diverged (a clip of tens of degrees during a tumble, where the
    smoother's linearisation is poor), and it stops there."""
    state, trace, kept = first, [], None
    for k in range(RELINEARISE_PASSES + 1):
        inp, args, forward, smooth = state[:4]
        dth, back = relinearised_increments(
            clip, np.asarray(args[2].dtheta_b)[: inp.n], np.asarray(forward.nav.q_nb),
            np.asarray(smooth.nav.q_nb), 2 * dec,
        )  # fmt: skip
        trace.append(back)
        left = float(np.sqrt(np.sum(np.square(back))))
        if kept is not None and left >= kept[0]:
            break
        kept = (left, state)
        if left < RELINEARISE_DONE_DEG or k == RELINEARISE_PASSES:
            break
        full = np.array(args[2].dtheta_b)
        full[: inp.n] = dth
        inp = inp._replace(imu=args[2]._replace(dtheta_b=jax.device_put(full)))
        args = (*args[:2], inp.imu, *args[3:])
        state = (inp, args) + _passes(
            log, "best: EKF + RTS again, clipped rows' lost rotation put back", run, args, dec,
            adapt=adapt, latency=latency,
        )  # fmt: skip
    return kept[1], trace


def clipped_rows(drop: Drop, inp: BestInputs, t_impact=None):
    """The drop's IMU rows clipped at the sensor's range before ``t_impact`` (the detected
    impact, s; None: the record's end) as a :class:`._saturation.Clipping`, or None where
    there is none (host arrays only: a campaign asks it of every drop)."""
    n = inp.n
    t = np.asarray(inp.imu.t)[:n]
    dth, dv = np.asarray(inp.imu.dtheta_b)[:n], np.asarray(inp.imu.dv_b)[:n]
    clip = clipping(t, dth, dv, *stated_ranges(drop.settings.raw))
    if t_impact is not None:
        before = (t[1:] <= float(t_impact))[:, None]
        clip = clip._replace(gyro=clip.gyro & before, accel=clip.accel & before)
    return clip if clip.any else None


def clipped_process_noise(drop: Drop, inp: BestInputs, forward, t_impact=None):
    """``(extra, clip, info)``: the filter's process noise over the drop's clipped IMU rows
    (:mod:`._saturation`; the lost angle resolved in NED through ``forward``'s nominal
    attitude, a first pass's) and the summary's block; None where no row is clipped before
    ``t_impact`` (the detected impact, s; None: the record's end). The landing shock clips
    many records, after the trajectory the drop is processed for: those rows are left as
    they were (no extra passes for them)."""
    clip = clipped_rows(drop, inp, t_impact)
    if clip is None:
        return None
    n = inp.n
    t = np.asarray(inp.imu.t)[:n]
    dth, dv = np.asarray(inp.imu.dtheta_b)[:n], np.asarray(inp.imu.dv_b)[:n]
    q = np.asarray(forward.nav.q_nb)[:n]
    extra = np.zeros((int(inp.imu.t.shape[0]) - 1, int(inp.cov0.shape[0])))
    extra[: n - 1] = clipping_process_noise(clip, dth, dv, q, extra.shape[1])
    info = clip.summary(t + drop.epoch)
    info["source"] = "rows at the full scale: lost angle as process noise, then put back"
    info["lost_angle_sigma_deg"] = np.rad2deg(np.sqrt(extra[:, 6:9].sum(axis=0))).tolist()
    info["lost_velocity_sigma_m_s"] = np.sqrt(extra[:, 3:6].sum(axis=0)).tolist()
    return jax.device_put(extra), clip, info


def adapt_outage(log: StepLog, inp: BestInputs, first, gate_lifted: bool, run=None):
    """The outage model adapted to the drop (``_outage``): ``(smooth, fix_updates, info)`` of
    the chosen pass; ``first``, ``(smooth, fix_updates)`` of the datasheet model's pass, where
    the start test passes, and with ``info`` None where there is no outage before the first
    fix. Shared by :func:`run_best` and the campaign (``_campaign``), so that a drop gives the
    same solution alone and in a campaign. ``run``: the filter and smoother
    (:func:`_run_filter` by default; with the clipped rows' process noise, ``run_best``)."""
    run = _run_filter if run is None else run
    t_fix = np.asarray(inp.fixes.t)
    t_fix = t_fix[np.isfinite(t_fix)]
    if t_fix.size == 0 or t_fix.min() - float(np.asarray(inp.imu.t)[0]) < MIN_OUTAGE_S:
        return *first, None
    args, dec = best_args(inp)
    cov0 = np.diagonal(np.asarray(inp.cov0))
    prior_var, prior_sensor = cov0[:3], np.sqrt(cov0[15:])

    def test(smooth):
        # whole arrays to the host (no eager slicing programs); on a CPU no copy
        move = np.asarray(smooth.correction)[0, :3]
        return start_test(move, prior_var, np.square(np.asarray(smooth.sigma)[0, :3]))

    def evaluate(alpha):
        noise, walk = scaled_noise(inp.noise, prior_sensor, alpha)
        forward, smooth = log.run(
            f"best: EKF + RTS again, outage model x{alpha:.3g}", run, *args[:4], noise,
            *args[5:7], walk, gate=not gate_lifted, decimation=dec,
        )  # fmt: skip
        return (smooth, forward.fix_updates), *test(smooth)

    (smooth, fix_updates), _, info = choose_outage_scale(evaluate, (first, *test(first[0])))
    return smooth, fix_updates, info


def adapt_gps_noise(fixes, fix_updates):
    """The fixes with their sigmas scaled down by the first pass's normalised innovations
    (:func:`pdpas_jax._estimation.noise_id.measurement_noise_scale`, position and velocity
    apart), or None where the stated sigmas pass the test or look too small; and the
    summary's block.

    A receiver's stated accuracy covers its slowly varying error too, which the filter's
    white-noise model cannot separate from the trajectory: the innovations show the part that
    varies from fix to fix, and that is what R must hold. The absolute position sigma stays
    floored at the stated per-fix sigma (:func:`best_solution`)."""
    applied = np.asarray(fix_updates.applied)
    nis = np.where(applied, np.asarray(fix_updates.nis), 0.0)
    dof = np.where(applied, np.asarray(fix_updates.dof), 0)
    # Lowered only: ``S = H P H^T + R`` with ``H P H^T >= 0``, so innovations far inside ``S``
    # can only mean R is too large; innovations far outside it may as well be a process model
    # too quiet (raising R there would throw good fixes away; the gate handles outliers).
    pos = measurement_noise_scale(nis[:, 0], dof[:, 0], max_scale=1.0)
    vel = measurement_noise_scale(nis[:, 1], dof[:, 1], max_scale=1.0)
    info = {
        "source": "normalised innovations of a first pass (two-sided chi-square test, 3 sigma)",
        "position_sigma_factor": float(np.sqrt(pos.scale)),
        "velocity_sigma_factor": float(np.sqrt(vel.scale)),
        "position_nis_per_dof": pos.ratio,
        "velocity_nis_per_dof": vel.ratio,
        "adapted": bool(pos.scale < 1.0 or vel.scale < 1.0),
    }
    if not info["adapted"]:
        return None, info
    scaled = fixes._replace(
        pos_sigma_m=jnp.asarray(fixes.pos_sigma_m) * np.sqrt(pos.scale),
        vel_sigma_m_s=jnp.asarray(fixes.vel_sigma_m_s) * np.sqrt(vel.scale),
    )
    return scaled, info


def best_solution(
    inp: BestInputs, smooth, fix_updates, gate_lifted: bool, *, sensor_track: bool = False
) -> Solution:
    """The best method's :class:`Solution` from a smoother run on :func:`best_inputs`
    (``smooth``: a SmoothResult, ``fix_updates``: the filter's per-fix UpdateInfo); with
    ``sensor_track``, its per-sample smoothed sensor errors too (``Solution.sensor_track``)."""
    smooth = trim(smooth, inp.n)
    fixes = inp.fixes
    sig = np.array(smooth.sigma)
    sig_rpy = np.asarray(smooth.sigma_rpy)
    # A receiver's position error is partly correlated over minutes, which the filter's
    # white-noise measurement model cannot know: averaging many fixes does not reduce that
    # part. The reported position sigma is floored, in quadrature, at it (receiver_axes: the
    # stated sigma's part above the white level measured on the run-in).
    t_fix = np.asarray(fixes.t)
    floor = np.zeros(3) if inp.pos_floor_m is None else np.asarray(inp.pos_floor_m)
    sig[:, 0:3] = np.hypot(sig[:, 0:3], floor[None, :])
    sigma = {
        "sigma_n": sig[:, 0],
        "sigma_e": sig[:, 1],
        "sigma_d": sig[:, 2],
        "sigma_vn": sig[:, 3],
        "sigma_ve": sig[:, 4],
        "sigma_vd": sig[:, 5],
        "sigma_roll_deg": np.rad2deg(sig_rpy[:, 0]),
        "sigma_pitch_deg": np.rad2deg(sig_rpy[:, 1]),
        "sigma_yaw_deg": np.rad2deg(sig_rpy[:, 2]),
    }
    k0 = 0
    rpy0 = initial_rpy_deg(smooth.nav.q_nb[k0])
    fitted = {
        "initial_attitude_deg": {"value": rpy0.tolist(), "sigma": sigma_rpy_at(sigma, k0)},
        # The smoothed biases are absolute: the filter starts them at ``errors``' biases.
        "gyro_bias_deg_h": {
            "value": (np.rad2deg(np.asarray(smooth.gyro_bias[k0])) * 3600).tolist(),
            "sigma": (np.rad2deg(sig[k0, 9:12]) * 3600).tolist(),
        },
        "accel_bias_mg": {
            "value": (np.asarray(smooth.accel_bias[k0]) / 9.80665e-3).tolist(),
            "sigma": (sig[k0, 12:15] / 9.80665e-3).tolist(),
        },
    }
    n_err = sig.shape[1]
    if n_err > 15:
        sens = np.asarray(smooth.sensor[k0])
        fitted["scale_factor_ppm"] = {
            "value": (sens[0:6] * 1e6).tolist(),
            "sigma": (sig[k0, 15:21] * 1e6).tolist(),
            "axes": "gyro x, y, z, accel x, y, z",
        }
    if n_err > 21:
        fitted["misalignment_mrad"] = {
            "value": (sens[6:12] * 1e3).tolist(),
            "sigma": (sig[k0, 21:27] * 1e3).tolist(),
            "axes": "gyro triad rotation x, y, z, accel triad rotation x, y, z",
        }
    upd = np.asarray(fix_updates.applied)
    rej = np.asarray(fix_updates.rejected)
    diagnostics = {
        "gps_fixes_offered": int(np.isfinite(t_fix).sum()),
        "gps_position_updates": int(upd[:, 0].sum()),
        "gps_velocity_updates": int(upd[:, 1].sum()),
        "gps_rejected_by_gate": int(rej.any(axis=1).sum()),
        "noise_model": "drop.toml [imu] priors" if inp.stated else "default tactical-MEMS priors",
        "gate_lifted": gate_lifted,
        "position_sigma_floor_m": np.asarray(floor, np.float64).tolist(),  # n, e, d
    }
    if inp.start is not None:
        diagnostics["start"] = inp.start
    if n_err > 15:
        prior = np.sqrt(np.diagonal(np.asarray(inp.cov0))[15:n_err])
        check = sensor_prior_check(np.asarray(smooth.sensor[k0])[: n_err - 15], prior)
        diagnostics["sensor_prior_check"] = check
        if check["beyond"]:
            diagnostics["warnings"] = [check["warning"]]
    track = None
    if sensor_track:
        track = {"gyro_bias": smooth.gyro_bias, "accel_bias": smooth.accel_bias}
        if n_err > 15:
            track["sensor"] = np.asarray(smooth.sensor)
        # their smoothed 1-sigma (N, n_err - 9): biases, then scale factors and misalignments
        track["sigma"] = np.asarray(smooth.sigma)[: inp.n, 9:]
    return Solution("best", smooth.nav, sigma, fitted, diagnostics, track)


#: fitted scale factors and misalignments further than this many prior sigmas from zero are
#: reported: a Gaussian prior puts 6e-7 of its mass there (per state)
PRIOR_Z_REPORT = 5.0
# multirate.EXTENDED_STATE's names as words ("gyro_misalign_x_rad" -> "gyro misalignment x")
_SENSOR_NAMES = tuple(
    n.removesuffix("_rad").replace("misalign", "misalignment").replace("_", " ")
    for n in EXTENDED_STATE
)


def sensor_prior_check(values: np.ndarray, prior_sigma: np.ndarray) -> dict:
    """The fitted scale factors and misalignments against the datasheet class's prior.

    A fitted value many prior sigmas from zero is no error of the sensor class the drop's
    datasheet names (``SensorPrior``); the filter's extra states are then absorbing something
    the model lacks (a fix latency, vibration, a time offset, units), and the states next to
    them (biases, attitude) may be off with it. Reported, not corrected.

    Args:
        values: (m,) fitted extra states (dimensionless scale factors, rad), in the order of
            ``multirate.EXTENDED_STATE`` (its first m).
        prior_sigma: (m,) their prior 1-sigmas.

    Returns:
        ``{"max_prior_z", "beyond": [{"state", "value", "prior_sigma", "z"}], "warning"}``,
        ``beyond`` the states past `PRIOR_Z_REPORT` (a warning sentence where any).
    """
    # Rounded (z to 0.01, the value to 1e-6: a ppm or a microradian) so that a drop's summary
    # is the same alone and in a campaign, whose batch changes the fit's last bits.
    z = np.abs(values) / prior_sigma
    beyond = [
        {
            "state": _SENSOR_NAMES[i],
            "value": round(float(values[i]), 6),
            "prior_sigma": float(prior_sigma[i]),
            "z": round(float(z[i]), 2),
        }
        for i in np.flatnonzero(z > PRIOR_Z_REPORT)
    ]
    out = {"max_prior_z": round(float(z.max()), 2), "beyond": beyond, "warning": None}
    if beyond:
        worst = max(beyond, key=lambda b: b["z"])
        unit = (1e6, "ppm") if "scale" in worst["state"] else (1e3, "mrad")
        out["warning"] = (
            f"best: the fitted {worst['state']} is {worst['value'] * unit[0]:.0f} {unit[1]}, "
            f"{worst['z']:.0f} times the prior sigma of the sensor's class "
            f"({worst['prior_sigma'] * unit[0]:.0f} {unit[1]}; {len(beyond)} state(s) beyond "
            f"{PRIOR_Z_REPORT:g}): not an error such a sensor has; the filter is absorbing one "
            "its model lacks (a fix latency, vibration, a time offset, units?)"
        )
    return out


def sigma_rpy_at(sigma: dict, k: int) -> list[float]:
    return [float(sigma[c][k]) for c in ("sigma_roll_deg", "sigma_pitch_deg", "sigma_yaw_deg")]


def run_best_flight(
    drop, imu, ic, errors, bias_sigma, events, log, gaps, gps_latency_s=None
) -> Solution:
    """The best method over a record with bridged IMU gaps: one filter and smoother across
    them, the bridge's measured error added as process noise over each span
    (:func:`_flight.gap_process_noise`). Without a bridged span it is :func:`run_best`
    (``gps_latency_s``: as there)."""
    t = np.asarray(imu.t)
    bridged = [g for g in gaps if not g.small and t[0] < g.t_end and g.t_start < t[-1]]
    if not bridged:
        return run_best(drop, imu, ic, errors, bias_sigma, events, log,
                        gps_latency_s=gps_latency_s)  # fmt: skip
    # the bridged spans' process noise: the filter's stored program with extra process noise
    # (as for clipped IMU rows, `_run_filter_extra`)
    inp = best_inputs(drop, imu, ic, errors, bias_sigma, events)
    extra = gap_process_noise(np.asarray(inp.imu.t), bridged, int(inp.cov0.shape[0]))
    args = (inp.initial, inp.cov0, inp.imu, inp.fixes, inp.noise, inp.lever, inp.errors)
    dec = max_decimation(np.asarray(inp.imu.t)[: inp.n], inp.fixes.t, BEST_DECIMATION)
    forward, smooth, gate_lifted, noise_info = _passes(
        log,
        "best: EKF forward + RTS smoother (across bridged IMU gaps)",
        _run_filter_extra,
        args,
        dec,
        adapt=True,
        latency=gps_latency_s,
        extra=jnp.asarray(extra),
    )
    sol = best_solution(inp, smooth, forward.fix_updates, gate_lifted)
    sol.diagnostics["gps_latency"] = noise_info.pop("gps_latency", None)
    sol.diagnostics["gps_noise_scale"] = noise_info
    sol.diagnostics["bridged_gaps"] = [
        {
            "t_start": g.t_start + drop.epoch,
            "t_end": g.t_end + drop.epoch,
            "growth": {k: np.asarray(v).tolist() for k, v in gap_growth(g).items()},
        }
        for g in bridged
    ]
    return sol
