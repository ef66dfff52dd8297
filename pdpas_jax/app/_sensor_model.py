"""The filter's sensor model for a drop: the noise densities and bias instabilities from
drop.toml's ``[imu]`` datasheet figures (a documented consumer-MEMS default where absent), and
the scale-factor/misalignment priors of the datasheet class."""

from __future__ import annotations

import math

from .._data.drop import Drop
from .._estimation.noise import (
    NoiseSpec,
    SensorPrior,
    inflate_bias_walk,
)
from .._estimation.noise_id import CONSUMER_MEMS_DEFAULT

G0 = 9.80665  # m/s^2, the g of "mg"


def noise_spec(drop: Drop):
    """The filter's IMU noise model from ``drop.toml``'s ``[imu]`` datasheet figures (defaults:
    the documented consumer MEMS), with the bias random walk inflated beyond the datasheet's
    instability (``_estimation.noise.BIAS_RW_INFLATION``: a datasheet's Allan floor is taken at
    constant temperature), and whether the drop stated it."""
    s = drop.settings
    spec = (
        s.gyro_arw_deg_rt_h,
        s.gyro_bias_instability_deg_h,
        s.accel_vrw_m_s_rt_h,
        s.accel_bias_instability_mg,
    )
    # A drop (or flight) that states nothing gets the documented consumer-MEMS default
    # (pdpas_jax._estimation.noise_id.CONSUMER_MEMS_DEFAULT), never a tactical grade: an
    # unknown sensor modelled too quiet makes the filter overconfident and its gate reject.
    d = CONSUMER_MEMS_DEFAULT.as_imu_settings()
    defaults = tuple(
        d[k]
        for k in (
            "gyro_arw_deg_rt_h",
            "gyro_bias_instability_deg_h",
            "accel_vrw_m_s_rt_h",
            "accel_bias_instability_mg",
        )
    )
    values = [d if v is None else float(v) for v, d in zip(spec, defaults, strict=True)]
    noise = inflate_bias_walk(NoiseSpec.from_datasheet(*values))
    return noise, all(v is not None for v in spec)


def turn_on_priors(drop: Drop, gyro_instability_rad_s: float, accel_instability_m_s2: float):
    """The 1-sigma turn-on biases the filter starts the biases with, ``(gyro rad/s, accel
    m/s^2)``: the ``[imu]`` table's ``gyro_turn_on_bias_deg_h`` / ``accel_turn_on_bias_mg``
    where stated (extra keys some importers write, e.g. NaveGo's ``gb_sta`` / ``ab_sta``), else
    ``max(10 x bias instability, 30 deg/h)`` and ``max(10 x bias instability, 3 mg)``. A prior
    far tighter than the sensor's real turn-on bias makes the filter push the bias it cannot
    take into the other error states (with 27 states: a common rotation of both triads, which
    trades one for one against the attitude)."""
    turn_on_g = max(10.0 * gyro_instability_rad_s, math.radians(30.0) / 3600.0)
    turn_on_a = max(10.0 * accel_instability_m_s2, 3e-3 * G0)
    imu_raw = (drop.settings.raw or {}).get("imu", {})
    if isinstance(imu_raw.get("gyro_turn_on_bias_deg_h"), (int, float)):
        turn_on_g = math.radians(abs(float(imu_raw["gyro_turn_on_bias_deg_h"]))) / 3600.0
    if isinstance(imu_raw.get("accel_turn_on_bias_mg"), (int, float)):
        turn_on_a = abs(float(imu_raw["accel_turn_on_bias_mg"])) * G0 * 1e-3
    return turn_on_g, turn_on_a


def sensor_prior(drop: Drop):

    s = drop.settings
    g = 10.0 if s.gyro_bias_instability_deg_h is None else float(s.gyro_bias_instability_deg_h)
    a = 0.5 if s.accel_bias_instability_mg is None else float(s.accel_bias_instability_mg)
    return SensorPrior.from_datasheet_class(g, a)
