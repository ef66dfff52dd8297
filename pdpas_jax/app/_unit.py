"""One IMU unit's calibration: the ``pdpas-unit/1`` file and how processing applies it.

``pdpas calibrate`` (``_calibrate.py``) writes the file; ``pdpas process --calibration`` and
``pdpas campaign --calibration`` (through :func:`~pdpas_jax.app._prepare.prepare_drop`'s
``calibration`` argument) apply it. This module is below both, so that the processing chain
does not import the calibration command.

Unit file format (``pdpas-unit/1``, TOML; every list is per body axis x, y, z; a 3 x 3
misalignment is a list of rows, ``M[i][j]`` the share of axis ``j`` read by sensor ``i``,
diagonal 0; NaN written as ``nan`` means "not determined")::

    schema = "pdpas-unit/1"
    unit = "name"                      # free text
    drops = ["cds-short-0001", ...]    # the flight runs used
    stationary_logs = [...]            # the motionless logs used
    created = "2025-01-01T00:00:00Z"

    [gyro]
    turn_on_bias_deg_h = [x, y, z]         # unit mean turn-on bias
    turn_on_bias_sigma_deg_h = [...]       # 1-sigma of that mean
    turn_on_spread_deg_h = [...]           # run-to-run 1-sigma about the mean
    arw_deg_rt_h = [...]                   # angle random walk (Allan -1/2 line at 1 s)
    bias_instability_deg_h = [...]         # Allan floor / 0.664
    scale_ppm = [...]                      # (measured = (I + diag(scale) + M) true + bias)
    scale_sigma_ppm = [...]
    misalignment_estimated = true          # false: the M entries below are absent (zero)
    misalignment_mrad = [[0, m01, m02], [m10, 0, m12], [m20, m21, 0]]
    misalignment_sigma_mrad = [[...], [...], [...]]

    [accel]                                # the same keys in mg, m/s/sqrt(h), ppm, mrad
    turn_on_bias_mg = [...]
    ...

    [fit]                                  # diagnostics of the joint fit
    drops = 10
    converged = [true, ...]
    rms_velocity_m_s = [...]               # per drop, norm of the per-axis RMS
    seconds = 12.3                         # the vmapped fit, warm where compiled before

Applying a unit to one of its drops (:func:`unit_corrections`, :func:`apply_calibration`):

1. the recorded increments are corrected for the unit's scale factors and misalignments
   (``pdpas_jax.correct_imu`` with zero biases: exact), before anything else reads them, so the
   stationary calibration, the levelling, the events and every method see the unit's axes;
2. the gyro bias and the vertical accelerometer bias still come from the drop's own
   stationary span (they change from run to run); the horizontal accelerometer bias, which
   no motionless span separates from tilt, starts at the unit's mean turn-on bias with the
   unit's run-to-run spread (and the mean's sigma) as its prior sigma instead of the generic
   ``max(10 x instability, 3 mg)``; without a stationary span every bias starts at the unit
   mean with that sigma;
3. the unit's noise densities and bias instabilities replace drop.toml's ``[imu]`` figures
   where the unit determined them (:func:`unit_settings`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .._core.errors import DropError
from .._core.imu import SensorErrors
from .._data.drop import Drop

SCHEMA = "pdpas-unit/1"
G0 = 9.80665
DEG_H = np.pi / 180.0 / 3600.0  # deg/h -> rad/s
MG = 1e-3 * G0  # mg -> m/s^2
RT_H = 60.0  # sqrt(h) in sqrt(s)


@dataclasses.dataclass
class UnitCalibration:
    """One IMU's error model in SI units (per body axis; NaN: not determined)."""

    unit: str
    drops: list
    stationary_logs: list
    gyro_turn_on: np.ndarray  # (3,) rad/s
    gyro_turn_on_sigma: np.ndarray
    gyro_turn_on_spread: np.ndarray
    accel_turn_on: np.ndarray  # (3,) m/s^2
    accel_turn_on_sigma: np.ndarray
    accel_turn_on_spread: np.ndarray
    gyro_white: np.ndarray  # (3,) rad/sqrt(s)
    gyro_bias_instability: np.ndarray  # (3,) rad/s
    accel_white: np.ndarray  # (3,) m/s/sqrt(s)
    accel_bias_instability: np.ndarray  # (3,) m/s^2
    gyro_scale: np.ndarray  # (3,)
    gyro_scale_sigma: np.ndarray
    accel_scale: np.ndarray  # (3,)
    accel_scale_sigma: np.ndarray
    fit: dict = dataclasses.field(default_factory=dict)
    created: str = ""
    # (3, 3) rad, zero diagonal (None: not estimated, applied as zero)
    gyro_misalign: np.ndarray | None = None
    gyro_misalign_sigma: np.ndarray | None = None
    accel_misalign: np.ndarray | None = None
    accel_misalign_sigma: np.ndarray | None = None


# (toml table, key, attribute, factor from SI to the file's unit)
_FIELDS = [
    ("gyro", "turn_on_bias_deg_h", "gyro_turn_on", 1 / DEG_H),
    ("gyro", "turn_on_bias_sigma_deg_h", "gyro_turn_on_sigma", 1 / DEG_H),
    ("gyro", "turn_on_spread_deg_h", "gyro_turn_on_spread", 1 / DEG_H),
    ("gyro", "arw_deg_rt_h", "gyro_white", 180.0 / np.pi * RT_H),
    ("gyro", "bias_instability_deg_h", "gyro_bias_instability", 1 / DEG_H),
    ("gyro", "scale_ppm", "gyro_scale", 1e6),
    ("gyro", "scale_sigma_ppm", "gyro_scale_sigma", 1e6),
    ("accel", "turn_on_bias_mg", "accel_turn_on", 1 / MG),
    ("accel", "turn_on_bias_sigma_mg", "accel_turn_on_sigma", 1 / MG),
    ("accel", "turn_on_spread_mg", "accel_turn_on_spread", 1 / MG),
    ("accel", "vrw_m_s_rt_h", "accel_white", RT_H),
    ("accel", "bias_instability_mg", "accel_bias_instability", 1 / MG),
    ("accel", "scale_ppm", "accel_scale", 1e6),
    ("accel", "scale_sigma_ppm", "accel_scale_sigma", 1e6),
]
_MATRIX_FIELDS = [
    ("misalignment_mrad", "misalign", 1e3),
    ("misalignment_sigma_mrad", "misalign_sigma", 1e3),
]


def _toml_value(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return (
            "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf") if math.isinf(x) else repr(x)
        )
    if isinstance(x, str):
        return '"' + x.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(x, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in list(x)) + "]"
    raise TypeError(f"cannot write {type(x).__name__} to TOML")


def unit_toml(unit: UnitCalibration) -> str:
    """The unit file's text (format in the module docstring)."""
    lines = [
        f"schema = {_toml_value(SCHEMA)}",
        f"unit = {_toml_value(unit.unit)}",
        f"drops = {_toml_value(unit.drops)}",
        f"stationary_logs = {_toml_value(unit.stationary_logs)}",
        f"created = {_toml_value(unit.created)}",
    ]
    for table in ("gyro", "accel"):
        lines += ["", f"[{table}]"]
        for tab, key, attr, k in _FIELDS:
            if tab == table:
                lines.append(f"{key} = {_toml_value(np.asarray(getattr(unit, attr)) * k)}")
        estimated = getattr(unit, f"{table}_misalign") is not None
        lines.append(f"misalignment_estimated = {_toml_value(estimated)}")
        if estimated:
            for key, attr, k in _MATRIX_FIELDS:
                m = np.asarray(getattr(unit, f"{table}_{attr}"), np.float64) * k
                lines.append(f"{key} = {_toml_value(m)}")
    lines += ["", "[fit]"]
    for key, v in unit.fit.items():
        lines.append(f"{key} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def write_unit(unit: UnitCalibration, path, overwrite: bool = False) -> Path:
    """Write the unit file (atomically; an existing file only with ``overwrite``)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists (use --overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(unit_toml(unit), encoding="utf-8")
    tmp.replace(path)
    return path


def load_unit(path) -> UnitCalibration:
    """Read a ``pdpas-unit/1`` file.

    Raises:
        DropError: naming the file and key of a missing or malformed entry.
    """
    path = Path(path)
    name = path.name
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DropError("unit calibration file not found", file=str(path)) from None
    except tomllib.TOMLDecodeError as e:
        raise DropError(f"not valid TOML: {e}", file=name) from None
    if doc.get("schema") != SCHEMA:
        raise DropError(f"expected schema {SCHEMA!r}, got {doc.get('schema')!r}", file=name,
                        column="schema")  # fmt: skip
    kw = {}
    for tab, key, attr, k in _FIELDS:
        v = doc.get(tab, {}).get(key)
        try:
            arr = np.asarray(v, np.float64)
            if arr.shape != (3,):
                raise ValueError
        except (TypeError, ValueError):
            raise DropError(f"expected 3 numbers (x, y, z), got {v!r}", file=name,
                            column=f"{tab}.{key}") from None  # fmt: skip
        kw[attr] = arr / k
    for tab in ("gyro", "accel"):
        if not doc.get(tab, {}).get("misalignment_estimated", False):
            continue
        for key, attr, k in _MATRIX_FIELDS:
            v = doc[tab].get(key)
            try:
                arr = np.asarray(v, np.float64)
                if arr.shape != (3, 3):
                    raise ValueError
            except (TypeError, ValueError):
                raise DropError(f"expected 3 rows of 3 numbers, got {v!r}", file=name,
                                column=f"{tab}.{key}") from None  # fmt: skip
            kw[f"{tab}_{attr}"] = arr / k
    return UnitCalibration(
        unit=str(doc.get("unit", "")),
        drops=list(doc.get("drops", [])),
        stationary_logs=list(doc.get("stationary_logs", [])),
        fit=dict(doc.get("fit", {})),
        created=str(doc.get("created", "")),
        **kw,
    )


def as_unit(calibration) -> UnitCalibration | None:
    """A :class:`UnitCalibration`, a path to a unit file (loaded), or None."""
    if calibration is None or isinstance(calibration, UnitCalibration):
        return calibration
    return load_unit(calibration)


# ------------------------------------------------------------------ applying a unit


def _off_diagonal(m) -> np.ndarray:
    m = np.nan_to_num(np.zeros((3, 3)) if m is None else np.asarray(m, np.float64))
    return m * (1.0 - np.eye(3))


def unit_corrections(unit: UnitCalibration) -> SensorErrors:
    """The unit's repeatable deterministic errors, biases zero: ``correct_imu`` with these
    removes the scale factors and misalignments exactly (step 1 of the module docstring)."""
    return SensorErrors.zeros()._replace(
        gyro_scale=jnp.asarray(np.nan_to_num(np.asarray(unit.gyro_scale, np.float64))),
        accel_scale=jnp.asarray(np.nan_to_num(np.asarray(unit.accel_scale, np.float64))),
        gyro_misalign=jnp.asarray(_off_diagonal(unit.gyro_misalign)),
        accel_misalign=jnp.asarray(_off_diagonal(unit.accel_misalign)),
    )


def unit_settings(unit: UnitCalibration) -> dict:
    """The ``DropSettings`` fields the unit's noise replaces (mean over axes, datasheet
    units), only those it determined (step 3 of the module docstring)."""
    settings = {}
    for field, value, k in (
        ("gyro_arw_deg_rt_h", unit.gyro_white, 180.0 / np.pi * RT_H),
        ("gyro_bias_instability_deg_h", unit.gyro_bias_instability, 1 / DEG_H),
        ("accel_vrw_m_s_rt_h", unit.accel_white, RT_H),
        ("accel_bias_instability_mg", unit.accel_bias_instability, 1 / MG),
    ):
        v = np.asarray(value, np.float64)
        if np.all(np.isfinite(v)):
            settings[field] = float(np.mean(v) * k)
    return settings


def with_unit_noise(drop: Drop, unit: UnitCalibration) -> Drop:
    """``drop`` with the unit's noise figures in its settings (:func:`unit_settings`)."""
    fields = unit_settings(unit)
    if not fields:
        return drop
    return dataclasses.replace(drop, settings=dataclasses.replace(drop.settings, **fields))


def apply_calibration(drop: Drop, unit: UnitCalibration, base, up_b=None):
    """The biases and bias priors a unit gives one of its drops (step 2 of the module
    docstring), from the drop's own stationary result on the CORRECTED increments.

    Args:
        drop: a loaded drop of this unit.
        unit: from :func:`load_unit` / ``calibrate_unit``.
        base: ``(errors, bias_sigma, info)`` of ``_initial.stationary_errors`` on the
            increments corrected with :func:`unit_corrections`.
        up_b: (3,) unit vector, body frame, of "up" in the stationary span (the mean specific
            force's direction); None when the drop has no stationary span.

    Returns:
        ``(errors, bias_sigma)``: ``errors`` a ``SensorErrors`` with constant biases (3,) and
        zero scale factors and misalignments (they are already removed from the increments);
        ``bias_sigma`` ``(gyro (3,) rad/s, accel (3,) m/s^2)``, the filter's initial bias
        sigmas.
    """
    errors0, (sig_g0, sig_a0), _ = base
    spread_g = np.hypot(
        np.nan_to_num(unit.gyro_turn_on_spread), np.nan_to_num(unit.gyro_turn_on_sigma)
    )
    spread_a = np.hypot(
        np.nan_to_num(unit.accel_turn_on_spread), np.nan_to_num(unit.accel_turn_on_sigma)
    )
    turn_on_a = np.nan_to_num(np.asarray(unit.accel_turn_on, np.float64))
    turn_on_g = np.nan_to_num(np.asarray(unit.gyro_turn_on, np.float64))
    known_a = np.all(np.isfinite(np.asarray(unit.accel_turn_on, np.float64)))
    if drop.settings.stationary is not None and up_b is not None:
        up = np.asarray(up_b, np.float64) / np.linalg.norm(up_b)
        g_bias = np.asarray(errors0.gyro_bias, np.float64)
        a0 = np.asarray(errors0.accel_bias, np.float64)
        if known_a:
            # the span's vertical bias, the unit's horizontal one
            a_bias = up * float(up @ a0) + (turn_on_a - up * float(up @ turn_on_a))
            w_up = np.abs(up)
            sig_a = w_up * np.asarray(sig_a0) + (1.0 - w_up) * np.where(
                spread_a > 0, spread_a, np.asarray(sig_a0)
            )
        else:
            a_bias, sig_a = a0, np.asarray(sig_a0)
        sig_g = np.asarray(sig_g0)
    else:
        g_bias, a_bias = turn_on_g, turn_on_a
        sig_g = np.where(spread_g > 0, spread_g, np.asarray(sig_g0))
        sig_a = np.where(spread_a > 0, spread_a, np.asarray(sig_a0))
    errors = SensorErrors.zeros()._replace(
        gyro_bias=jnp.asarray(g_bias), accel_bias=jnp.asarray(a_bias)
    )
    return errors, (sig_g, sig_a)


def span_up(imu, span) -> np.ndarray | None:
    """(3,) body-frame "up" of a motionless span: the direction of its mean specific force
    (``imu`` an ``Imu`` of increments; None without a span or samples in it)."""
    if span is None:
        return None
    t = np.asarray(imu.t)
    sel = (t >= span[0]) & (t <= span[1])
    if sel.sum() < 2:
        return None
    f = np.asarray(imu.dv_b)[sel].sum(0)
    return f / np.linalg.norm(f)
