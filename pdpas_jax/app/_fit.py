"""The fit method (``pdpas process --method fit``): the design card's whole-drop exact-gradient
fit as a full processing method.

One joint fit (``calibration.fit_joint``, one compiled Levenberg-Marquardt loop over the full
mechanization) of everything a drop's INS run depends on, to the payload's GPS velocities and
positions from GPS acquisition after exit to impact:

* the Euler angles and velocity at the start of the processed span (the aircraft IC's values
  and sigmas as priors);
* the start position through the antenna-to-load-station offset (the aircraft anchor of
  ``calibration.joint_problem``; a free NED offset without a 1553 bus), the aircraft antenna
  taken from the whole run-in (the bus and the pre-exit re-broadcast fixes blended,
  :func:`runin_anchor`), as the best method starts;
* cubic B-spline biases on all six channels, knots every :data:`KNOT_SPACING_S`, tied to the
  stationary span's biases (their sigmas) and smoothed by the IMU specification;
* scale factors and the six misalignments of each triad (the datasheet class's sigmas, also
  after ``--calibration`` removed the unit's own: the unit's residual sigmas are not passed on);
* the GPS lever arm (drop.toml's prior, 0.1 m) and a constant GPS position offset.

The solution is the fitted forward mechanization from the start (first motion minus the
pre-roll) to the end: through the outage between exit and GPS acquisition it is the INS run
from the fitted state with the fitted sensor errors, so its error there is the fit's
uncertainty carried by the mechanization (no filter, no smoother). Fixes after impact are not
used (the shock's saturation is not modelled by the fit). The record is padded to the shape
buckets of ``_records`` so drops of similar length share one compilation.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

import calibration as cal

from .._core.earth import radii
from .._data.drop import Drop
from .._data.fixes import fixes_from_drop, origin_of
from .._estimation.events import Events
from ._prepare import Prepared
from ._records import SHAPE_BUCKET, Solution, initial_rpy_deg, pad_imu, trim
from ._sensor_model import noise_spec, sensor_prior
from ._steps import StepLog

KNOT_SPACING_S = 5.0  # bias-spline knots
FIT_FIX_BUCKET = 256  # fixes, padded to a multiple (one compilation per bucket)
FIT_CONFIG = cal.JointConfig(fit_scale=True, fit_misalignment=True)


def runin_anchor(aircraft: cal.AircraftIC, runin: cal.RunInAntenna) -> cal.AircraftIC:
    """``aircraft`` with its antenna at the whole run-in's position (the 1553 bus and the
    pre-exit re-broadcast fixes blended, ``calibration.runin_antenna``): the start the best
    method takes (``_initial.runin_start``), so that the fitted antenna-to-load-station offset
    is measured from the antenna the re-broadcast fixes saw, not from one bus sample (metres
    off: the fit's position offset then took the bus error and carried it, through the
    anchor, into the whole solution)."""
    ac = aircraft.aircraft
    R_M, R_N = (float(x) for x in radii(ac.lat_rad))
    h = float(ac.h_m)
    dn = np.asarray(runin.correction_n, np.float64)  # NED, added to the bus antenna
    ac = ac._replace(
        lat_rad=ac.lat_rad + dn[0] / (R_M + h),
        lon_rad=ac.lon_rad + dn[1] / ((R_N + h) * np.cos(float(ac.lat_rad))),
        h_m=ac.h_m - dn[2],
    )
    return aircraft._replace(aircraft=ac, runin=runin)


def fit_problem(drop: Drop, prep: Prepared, events: Events) -> tuple[cal.JointProblem, int]:
    """The whole-drop joint problem of ``prep`` (padded) and the number of real samples."""
    s = drop.settings
    imu, n = pad_imu(prep.imu, SHAPE_BUCKET)
    t = np.asarray(prep.imu.t)
    # The payload's own fixes: from GPS acquisition after exit (the record's rows just after
    # the detected exit can still be the aircraft's re-broadcast antenna, tens of metres
    # away, which a least-squares fit cannot reject as the filter's gate does), to impact.
    if events.gps_acquired is not None:
        t_from, after = float(events.gps_acquired), False
    else:
        t_from, after = (events.exit if events.exit is not None else float(t[0])) + 0.5, True
    t_end = events.impact if events.impact is not None else float(t[-1])
    fixes = fixes_from_drop(drop, t_from, t_end, after=after, bucket=FIT_FIX_BUCKET)
    ic = prep.ic
    aircraft = None
    if s.kind == "drop" and drop.bus1553 is not None and len(drop.bus1553):
        tb = drop.bus1553["t"].to_numpy(np.float64)
        aircraft = cal.aircraft_initial_state(drop, float(np.clip(t[0], tb[0], tb[-1])))
        if ic.runin is not None:
            aircraft = runin_anchor(aircraft, ic.runin)
    prior = sensor_prior(drop)
    g_sig = np.maximum(np.asarray(prep.bias_sigma[0], np.float64), 1e-9)  # rad/s
    a_sig = np.maximum(np.asarray(prep.bias_sigma[1], np.float64), 1e-8)  # m/s^2
    spec = cal.PriorSpec.from_settings(
        s,
        rpy_sigma_deg=tuple(np.rad2deg(np.asarray(ic.sigma["att_rad"], np.float64))),
        v_sigma_m_s=tuple(np.maximum(np.asarray(ic.sigma["vel_m_s"], np.float64), 0.05)),
        anchor_sigma_m=(1.0, 0.5, 0.5) if aircraft is not None else tuple(ic.sigma["pos_m"]),
        lever_arm_sigma_m=(0.1, 0.1, 0.1),
        gyro_level=tuple(np.asarray(prep.errors.gyro_bias, np.float64)),
        gyro_level_sigma=tuple(g_sig),
        accel_level=tuple(np.asarray(prep.errors.accel_bias, np.float64)),
        accel_level_sigma=tuple(a_sig),
        gyro_scale_sigma=float(prior.gyro_scale),
        accel_scale_sigma=float(prior.accel_scale),
        gyro_misalign_sigma_rad=float(prior.gyro_misalign_rad),
        accel_misalign_sigma_rad=float(prior.accel_misalign_rad),
    )
    # A stated zero (a perfect sensor, the simulator's ideal preset) is floored: a zero sigma
    # would divide the smoothness and level residuals by zero.
    for field in ("gyro_bias_instability_deg_h", "accel_bias_instability_mg"):
        floor = 1e-3  # deg/h, mg
        v = getattr(spec, field)
        if v is not None and v < floor:
            spec = dataclasses.replace(spec, **{field: floor})
    if spec.gyro_bias_instability_deg_h is None or spec.accel_bias_instability_mg is None:
        # the splines' smoothness from the filter's noise model (the consumer-MEMS default)
        noise, _ = noise_spec(drop)
        spec = dataclasses.replace(
            spec,
            gyro_bias_instability_deg_h=float(noise.gyro_bias_sigma) * 180 / math.pi * 3600,
            accel_bias_instability_mg=float(noise.accel_bias_sigma) / 9.80665e-3,
        )
    state = ic.state._replace(t=jnp.asarray(imu.t[0], jnp.float64))
    problem = cal.joint_problem(
        state, imu, fixes, origin=origin_of(drop), knot_spacing_s=KNOT_SPACING_S, priors=spec,
        aircraft=aircraft,
    )  # fmt: skip
    return problem, n


def run_fit(drop: Drop, prep: Prepared, log: StepLog) -> Solution:
    """The fit method's :class:`Solution` (module docstring)."""
    problem, n = fit_problem(drop, prep, prep.events)
    t0, c0 = time.perf_counter(), time.process_time()
    fit = log.run("fit: whole-drop joint fit (ICs, bias splines, scale, misalignment, lever)",
                  cal.fit_joint, problem, FIT_CONFIG)  # fmt: skip
    jax.block_until_ready(fit.trajectory)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    nav = trim(fit.trajectory, n)
    # The fitted start precedes the stated first motion by the pre-roll (finish_drop cuts it).
    k_fm = int(np.searchsorted(np.asarray(prep.imu.t), drop.settings.first_motion))
    rpy0 = initial_rpy_deg(nav.q_nb[k_fm])
    p, sg = fit.params, fit.sigma
    fitted = {
        "initial_attitude_deg": {"value": rpy0.tolist(),
                                 "sigma": np.rad2deg(np.asarray(sg.rpy)).tolist()},  # fmt: skip
        "gps_lever_arm_m": {"value": np.asarray(p.lever_arm_b).tolist(),
                            "sigma": np.asarray(sg.lever_arm_b).tolist()},  # fmt: skip
        "antenna_to_load_station_m": {"value": np.asarray(p.anchor).tolist(),
                                      "sigma": np.asarray(sg.anchor).tolist()},  # fmt: skip
        "gyro_scale_ppm": {"value": (np.asarray(p.gyro_scale) * 1e6).tolist(),
                           "sigma": (np.asarray(sg.gyro_scale) * 1e6).tolist()},  # fmt: skip
        "accel_scale_ppm": {"value": (np.asarray(p.accel_scale) * 1e6).tolist(),
                            "sigma": (np.asarray(sg.accel_scale) * 1e6).tolist()},  # fmt: skip
        "gyro_misalign_mrad": {"value": (np.asarray(p.gyro_misalign) * 1e3).tolist(),
                               "sigma": (np.asarray(sg.gyro_misalign) * 1e3).tolist(),
                               "order": [list(x) for x in cal.OFF_DIAGONAL]},  # fmt: skip
        "accel_misalign_mrad": {"value": (np.asarray(p.accel_misalign) * 1e3).tolist(),
                                "sigma": (np.asarray(sg.accel_misalign) * 1e3).tolist(),
                                "order": [list(x) for x in cal.OFF_DIAGONAL]},  # fmt: skip
        "gps_position_offset_m": np.asarray(p.position_bias).tolist(),
    }
    diagnostics = {
        "converged": bool(fit.converged),
        "iterations": int(fit.iterations),
        "rms_velocity_m_s": np.asarray(fit.rms_velocity).tolist(),
        "rms_position_m": np.asarray(fit.rms_position).tolist(),
        "fixes": int(np.sum(np.asarray(problem.fixes.weight) > 0)),
        "spline_knots": int(problem.coef0.shape[0]),
        "fit_seconds": round(seconds, 4),
        # all threads' CPU seconds: on a shared machine the wall time counts the waits too
        "fit_cpu_seconds": round(cpu, 4),
    }
    return Solution("fit", nav, None, fitted, diagnostics)
