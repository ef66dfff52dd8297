"""Steps 2-5 of the chain, shared by processing, campaigns, refits and the real-time estimator:
IMU increments (gaps bridged), events, stationary biases, initial conditions; for drops and for
flights (``kind = "flight"``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import calibration as cal

from .._core.imu import SensorErrors, correct_imu
from .._core.state import Imu
from .._data.drop import Drop
from .._data.fixes import imu_from_drop
from .._data.gaps import find_gaps
from .._estimation.events import Events, detect_events
from .._estimation.noise_id import CONSUMER_MEMS_DEFAULT
from ._flight import (
    flight_biases,
    flight_initial_state,
    heading_start,
)
from ._initial import (
    InitialConditions,
    aircraft_initial_conditions,
    gps_initial_conditions,
    stationary_errors,
)
from ._records import PRE_ROLL_S, slice_imu
from ._sensor_model import turn_on_priors
from ._steps import StepLog
from ._unit import UnitCalibration, apply_calibration, span_up, unit_corrections


class Prepared(NamedTuple):
    """A drop's inputs to the methods: events, stationary errors, the processed IMU span and
    the initial conditions (see :func:`prepare_drop`)."""

    events: Events
    errors: SensorErrors
    bias_sigma: tuple
    stationary: dict
    imu: Imu  # from PRE_ROLL_S before first motion to the end of the record
    ic: InitialConditions
    gaps: tuple = ()  # _data.gaps.ImuGap of every bridged IMU span (flights, logger dropouts)
    flight: dict | None = None  # a flight's alignment and noise model (summary.json)


def calibrated_imu(imu: Imu, calibration: UnitCalibration | None, log: StepLog) -> Imu:
    """``imu`` with a unit's scale factors and misalignments removed (``_unit``, step 1)."""
    if calibration is None:
        return imu
    return log.run("unit calibration: scale factors and misalignments removed", correct_imu,
                   imu, unit_corrections(calibration))  # fmt: skip


def prepare_drop(
    drop: Drop,
    log: StepLog,
    *,
    yaw0_rad: float = 0.0,
    calibration: UnitCalibration | None = None,
    on_events=None,
) -> Prepared:
    """Steps 2-5 of the chain: IMU increments, events, stationary biases, initial conditions.

    A flight (``kind = "flight"``) goes through :func:`prepare_flight` instead (``yaw0_rad``:
    the first yaw hypothesis of its heading bank; a drop ignores it). ``calibration``: the
    drop's IMU unit (``pdpas process --calibration``; ``_unit`` steps 1-3: increments
    corrected, biases and bias priors, the best method's sensor priors); its noise figures
    (step 4) are the caller's to put in the settings first (``_unit.with_unit_noise``, as
    ``process_drop`` and ``process_campaign`` do). ``on_events(imu, events)``: called with the
    sliced IMU and the events before the stationary calibration (``process_drop`` starts the
    best method's compilation there on a first run)."""
    s = drop.settings
    if s.kind == "flight":
        prep = prepare_flight(drop, log, yaw0_rad=yaw0_rad, calibration=calibration)
        return _with_unit_note(prep, calibration)
    imu_all = log.run("IMU as increments", imu_from_drop, drop)
    imu_all = calibrated_imu(imu_all, calibration, log)
    t_all = np.asarray(imu_all.t)
    events = log.run(
        "detect exit, opening, impact, GPS acquisition",
        detect_events,
        t_all,
        np.asarray(imu_all.dv_b),
        drop.gps["t"].to_numpy(),
        s.first_motion,
        source=s.imu_file,
        dtheta_b=np.asarray(imu_all.dtheta_b),
    )
    t_start = max(float(t_all[0]), s.first_motion - PRE_ROLL_S)
    imu = slice_imu(imu_all, t_start)
    if on_events is not None:
        on_events(imu, events)
    start = start_state(drop, imu_all, float(np.asarray(imu.t)[0]), log)
    prep = Prepared(events, start.errors, start.bias_sigma, start.stationary, imu, start.ic)
    if calibration is not None:
        base = (start.errors, start.bias_sigma, start.stationary)
        errors, bias_sigma = apply_calibration(drop, calibration, base,
                                               span_up(imu_all, s.stationary))  # fmt: skip
        prep = prep._replace(errors=errors, bias_sigma=bias_sigma)
    return _with_unit_note(prep, calibration)


def _with_unit_note(prep: Prepared, calibration) -> Prepared:
    """A note of the unit in the summary's stationary section."""
    if calibration is None:
        return prep
    stationary = dict(prep.stationary or {})
    stationary["unit_calibration"] = {
        "unit": calibration.unit,
        "drops": list(calibration.drops),
        "misalignment_estimated": calibration.gyro_misalign is not None,
    }
    return prep._replace(stationary=stationary)


class StartState(NamedTuple):
    """What the INS and filter start from (see :func:`start_state`)."""

    errors: SensorErrors  # constant sensor errors from the stationary span
    bias_sigma: tuple  # (gyro (3,) rad/s, accel (3,) m/s^2) 1-sigma the filter starts with
    stationary: dict  # the stationary calibration's report (summary.json)
    ic: InitialConditions  # the state at t0 and its sigmas


def start_state(drop: Drop, imu: Imu, t0: float, log: StepLog) -> StartState:
    """Steps 2-3 of the chain, shared by :func:`prepare_drop` and the real-time estimator
    (``RealtimeEstimator.from_drop``): the stationary-span biases, the levelling before ``t0``
    and the initial conditions at ``t0`` (from the 1553 bus where there is one, else GPS and
    levelling). ``imu`` may end at ``t0`` (the real-time estimator knows nothing later) or run
    on (processing): only its samples up to ``t0`` and in the stationary span are used."""
    errors, bias_sigma, stationary = stationary_errors(drop, imu, log)
    level = cal.levelled_rpy(imu, t0)
    if drop.bus1553 is not None and len(drop.bus1553):
        ic = log.run(
            "initial conditions from aircraft data",
            aircraft_initial_conditions,
            drop,
            t0,
            level,
            imu=imu,
            gyro_bias=errors.gyro_bias,
            gyro_bias_sigma=bias_sigma[0],
        )
    else:
        ic = log.run(
            "initial conditions from GPS and levelling", gps_initial_conditions, drop, t0, level
        )
    return StartState(errors, bias_sigma, stationary, ic)


def bridge_gaps_spans(drop: Drop) -> list:
    """The record's IMU gap spans (:func:`pdpas_jax._data.gaps.find_gaps`)."""

    return find_gaps(drop.imu["t"].to_numpy(np.float64), drop.settings.imu_rate_hz)


def flight_events(drop: Drop, t_imu: np.ndarray) -> Events:
    """A flight's events: none of a drop's (no exit, opening or impact is looked for); GPS
    acquired at its first fix, motion from the first IMU sample (or ``first_motion``)."""
    g = drop.gps["t"].to_numpy(np.float64)
    acq = float(g[g >= t_imu[0]][0]) if (g >= t_imu[0]).any() else None
    return Events(
        first_motion=float(drop.settings.first_motion),
        exit=None,
        opening_shock=None,
        opening_peak_g=None,
        gps_lost=None,
        gps_acquired=acq,
        impact=None,
        end=float(t_imu[-1]),
    )


def flight_start_state(drop: Drop, imu: Imu, log: StepLog, yaw0_rad: float = 0.0):
    """A flight's start at ``imu.t[0]``, shared by :func:`prepare_flight` and the real-time
    estimator (``RealtimeEstimator.from_drop``): the heading found in flight
    (:func:`_flight.heading_start`; ``imu`` and ``drop.gps`` may end where the heading is
    known, the real-time estimator knows nothing later), position and velocity from GPS, the
    biases of a motionless span at the start (:func:`_flight.flight_biases`).

    Returns ``(HeadingStart, InitialConditions, SensorErrors, bias sigmas, bias report)``."""
    s = drop.settings
    start = log.run("heading from the yaw bank (flight)", heading_start, drop, imu, yaw0_rad)
    state, sigma = flight_initial_state(drop, start)
    ic = InitialConditions(state, sigma, start.source)
    noise = {
        k: getattr(s, k) if getattr(s, k) is not None else d
        for k, d in CONSUMER_MEMS_DEFAULT.as_imu_settings().items()
    }
    turn_on = turn_on_priors(
        drop,
        np.deg2rad(noise["gyro_bias_instability_deg_h"]) / 3600.0,
        noise["accel_bias_instability_mg"] * 9.80665e-3,
    )
    errors, bias_sigma, info = flight_biases(imu, start, float(state.lat_rad), noise, turn_on)
    return start, ic, errors, bias_sigma, info


def prepare_flight(
    drop: Drop, log: StepLog, *, yaw0_rad: float = 0.0, calibration=None
) -> Prepared:
    """:func:`prepare_drop` for a flight: no aircraft phase and no drop events; the solution
    from ``first_motion`` (the first IMU sample unless stated); the initial condition from GPS
    and the heading found in flight (:func:`_flight.heading_start`); biases from a motionless
    span at the start (:func:`_flight.flight_biases`). ``calibration``: a unit whose scale
    factors and misalignments are removed from the increments first (its biases are not used:
    a flight's come from its own record)."""
    s = drop.settings
    imu_all = log.run("IMU as increments", imu_from_drop, drop)
    imu_all = calibrated_imu(imu_all, calibration, log)
    imu = slice_imu(imu_all, float(s.first_motion))
    t = np.asarray(imu.t)
    events = flight_events(drop, t)
    start, ic, errors, bias_sigma, info = flight_start_state(drop, imu, log, yaw0_rad)
    flight = {
        "alignment": {
            "source": start.source,
            "t_heading_known": None if start.t_known is None else start.t_known + drop.epoch,
            "converged": start.converged,
            "rpy_deg_at_start": np.rad2deg(start.rpy_rad).tolist(),
            "sigma_rpy_deg_at_start": np.rad2deg(start.sigma_rpy_rad).tolist(),
            "yaw0_hypothesis_deg": float(np.rad2deg(yaw0_rad)),
        }
    }
    return Prepared(events, errors, bias_sigma, info, imu, ic, (), flight)
