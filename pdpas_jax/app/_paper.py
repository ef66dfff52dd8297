"""The published PDPAS chain (Tiaden and Yakimenko 2008, section IV): forward INS from the
aircraft initial conditions, Euler-IC re-fits to the GPS velocity every 5 s after acquisition."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import calibration as cal

from .._core.earth import geodetic_to_ned, ned_to_geodetic
from .._core.imu import SensorErrors
from .._core.mechanize import _strapdown_jit, auto_block_size, validate_inputs
from .._core.rotation import dcm_from_rpy, rpy_from_quat
from .._core.state import Imu
from .._data.drop import Drop
from .._data.fixes import fixes_from_drop, origin_of
from .._estimation.events import Events
from . import _executables
from ._initial import InitialConditions
from ._records import Solution, _state_at, pad_imu, trim
from ._steps import StepLog

EULER_WINDOW_S = 5.0  # the paper's Euler-IC update interval


def _euler_config():
    # A 5 s window is short: the sequential mechanization compiles several times faster under
    # jacfwd than the parallel one and runs as fast at this length.
    return cal.EulerFitConfig(method="sequential")


_EULER_CONFIG = None

# The window fit, jitted once; called through the stored executables (_executables), so a warm
# process neither traces nor lowers it (the first re-fit of a run otherwise costs seconds).
_solve_euler_jit = jax.jit(cal.solve_euler_ic, static_argnames=("config",))


def mechanize(initial, imu, errors):
    """``pdpas_jax.mechanize`` (validated, parallel, default block) through the stored
    executables: the same compiled program, without tracing it in a warm process."""
    validate_inputs(initial, imu)
    block_size = auto_block_size(float(np.median(np.diff(np.asarray(imu.t)))))
    initial = initial._replace(t=jnp.asarray(imu.t[0], jnp.float64))
    return _executables.call(
        "strapdown",
        _strapdown_jit,
        initial,
        imu,
        errors,
        backward=False,
        method="parallel",
        block_size=block_size,
        iterations=3,
    )


@jax.jit
def _position_reset(lat_rad, lon_rad, h_m, q_nb, lever_arm_b, origin):
    """The IMU's geodetic position under a GPS fix: the antenna's fix carried back along the
    lever arm (attitude ``q_nb``). One program (not ~40 eager operations per Euler window)."""
    r_fix = geodetic_to_ned(lat_rad, lon_rad, h_m, origin)
    C_nb = dcm_from_rpy(rpy_from_quat(q_nb))
    return ned_to_geodetic(r_fix - C_nb @ lever_arm_b, origin)


def run_paper(
    drop: Drop, imu: Imu, ic: InitialConditions, errors: SensorErrors, events: Events, log: StepLog
) -> Solution:
    """The published pipeline: forward INS from the aircraft IC with constant stationary
    biases; after GPS acquisition, every 5 s, the Euler angles and velocity at the window's
    start are re-fitted to the window's GPS velocities (paper IV.D), the position is reset to
    the GPS fix (lever arm removed), and the INS is re-run forward from there."""
    global _EULER_CONFIG

    if _EULER_CONFIG is None:
        _EULER_CONFIG = _euler_config()
    lever = np.asarray(drop.settings.gps_lever_arm_m, np.float64)
    # Host copies: the windows and pieces below are sliced and joined in NumPy (each slice of
    # a device array would be one more small XLA program to trace, lower and load per run).
    imu = jax.tree.map(np.asarray, imu)
    padded, n = pad_imu(imu)
    traj = trim(
        log.run("paper: forward INS from aircraft IC", mechanize, ic.state, padded, errors), n
    )
    fits = []
    if events.gps_acquired is None:
        return Solution("paper", traj, None, {"euler_fits": fits}, {})
    t = np.asarray(imu.t)
    t_stop = events.impact if events.impact is not None else t[-1]
    # Windows of one fixed length (one compilation for every fit and re-run of a drop).
    width = int(round(EULER_WINDOW_S / np.median(np.diff(t))))
    k_a = int(np.searchsorted(t, events.gps_acquired))
    k_stop = int(np.searchsorted(t, t_stop))
    starts = range(k_a, min(k_stop, t.size - 1) - width + 1, width)
    n_fix = int(np.ceil(EULER_WINDOW_S * 10.0)) + 2  # padded fix count
    origin = origin_of(drop)
    t0, load0 = time.perf_counter(), _executables.executable_seconds()
    state = _state_at(traj, k_a)
    pieces = [jax.tree.map(lambda x: x[:k_a], traj)]  # trim gives host arrays
    for k in starts:
        window = jax.tree.map(lambda x, k=k: x[k : k + width + 1], imu)
        tw = np.asarray(window.t)
        fixes = fixes_from_drop(drop, tw[0], tw[-1], size=n_fix)
        # fixes.weight in NumPy (a JAX operation is one more program to load per process)
        if int(np.isfinite(np.asarray(fixes.t)).sum()) >= 3:
            # Position update: the window's first fix, carried from the antenna to the IMU.
            first = int(np.flatnonzero(np.isfinite(np.asarray(fixes.t)))[0])
            llh = [np.asarray(x)[first] for x in (fixes.lat_rad, fixes.lon_rad, fixes.h_m)]
            lat, lon, h = _executables.call(
                "paper_position_reset", _position_reset, *llh, state.q_nb, lever, origin
            )
            guess = state._replace(lat_rad=lat, lon_rad=lon, h_m=h)
            problem = cal.euler_problem(
                guess,
                window,
                fixes,
                errors=errors,
                lever_arm_b=lever,
                prior_sigma_rpy_deg=(5.0, 5.0, 10.0),
                prior_sigma_v_m_s=(5.0, 5.0, 5.0),
            )
            # cal.fit_euler_ic's validated problem and compiled solve, as one stored program
            fit = _executables.call("euler_ic", _solve_euler_jit, problem, config=_EULER_CONFIG)
            state = fit.initial
            fits.append(
                {
                    "t": float(tw[0]),
                    "rpy_deg": np.rad2deg(np.asarray(fit.rpy)).tolist(),
                    "rpy_sigma_deg": np.rad2deg(np.asarray(fit.uncertainty.sigma[:3])).tolist(),
                    "yaw_observable": bool(fit.yaw_observable),
                    "residual_rms_m_s": float(fit.rms),
                }
            )
        run = mechanize(state, window, errors)
        run = jax.tree.map(np.asarray, run)
        pieces.append(jax.tree.map(lambda x: x[:-1], run))
        state = _state_at(run, -1)
    k_end = k_a + len(starts) * width
    # The tail padded to the forward INS's length: the same program (one executable fewer to
    # load per run); a forward run is causal, so the padding changes none of the tail's samples
    # (tests/test_paper.py).
    tail, n_tail = pad_imu(jax.tree.map(lambda x: x[k_end:], imu), length=int(padded.t.shape[0]))
    pieces.append(trim(mechanize(state, tail, errors), n_tail))
    traj = jax.tree.map(lambda *xs: np.concatenate(xs), *pieces)
    # The programs' one-time loading (or compiling) in this process is logged as its own step:
    # a re-fit, once they are loaded, takes milliseconds.
    load_s = _executables.executable_seconds() - load0
    fit_s = time.perf_counter() - t0 - load_s
    for step, seconds in (
        ("paper: re-fit programs loaded or compiled", load_s),
        (f"paper: Euler-IC re-fits ({len(fits)})", fit_s),
    ):
        log.steps.append({"step": step, "seconds": round(seconds, 4)})
        if log.progress:
            log.progress(f"  {step:<46s} {seconds:7.2f} s")
    return Solution("paper", traj, None, {"euler_fits": fits}, {})
