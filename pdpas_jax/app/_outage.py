"""The best method's outage error model adapted to the drop: one scalar on the IMU's in-run
error process, chosen by maximum likelihood from the drop's own data (issue 13).

Why. The filter's sensor model comes from ``drop.toml``'s datasheet figures
(``_sensor_model``); a datasheet is not the sensor. Over the GPS outage after exit the
smoother carries the descent's information back to the start through that model: where the
sensor wanders more than the model says (thermal drift, a scale factor or misalignment that
changes with the opening shock's specific forces), the smoothed outage is overconfident and
pulls the start away from a good start prior; where it wanders less, the sigmas are too wide.

The data that decides. The smoother's start is the start prior (the run-in blend, measured
before exit and independent of the descent's fixes) combined with what the descent says about
the start through the outage model. For a linear-Gaussian smoother the move from the prior,
``d = x_s - x_p``, has covariance ``P_p - P_s`` (``P_p``, ``P_s``: prior and smoothed start
covariance), and ``d0 = P_p (P_p - P_s)^-1 d``, the difference between the backward estimate
through the outage and the prior, is the innovation of the prior against the descent (Rauch,
Tung and Striebel 1965; the two-filter form of Fraser and Potter 1969), with covariance
``P_p + P_b = P_p (P_p - P_s)^-1 P_p``. Its negative log-likelihood, per axis (the position's
diagonal)::

    m2ll(alpha) = sum_axes [ d^2 / (P_p - P_s) + log(P_p^2 / (P_p - P_s)) ]

is the part of the drop's likelihood that the outage model decides (the reacquisition jump seen
from the start). ``alpha`` enters through ``P_b`` (the outage's uncertainty) and ``d``.

The model family (:func:`scaled_noise`): ``alpha`` multiplies the variance of the in-run
sensor error process, the gyro and accelerometer bias random walks (:class:`NoiseSpec`, already
``BIAS_RW_INFLATION`` times the datasheet's instability); above 1 the excess also lets the
accelerometer scale factors walk, ``(alpha - 1)`` times a random walk that spreads each by its
prior 1-sigma over :data:`SENSOR_WALK_TIME_S` (``mr_filter``'s ``sensor_rw``): the opening
shock (several g) and the canopy's 1 g weigh a scale factor differently, and a constant one
fitted on the descent is carried back through the shock. Measured on simulated drops (pre-GPS
RMS horizontal / vertical, 2-sigma coverage; personnel consumer seed 2000 and guided consumer
seed 1001, datasheet model 2.15 / 2.45 m, 46 % and 1.87 / 0.76 m, 90 %): the bias walk alone
does not make the outage honest (seed 2000 at 64x: 3.17 / 1.72 m, 74 %); at 4x with the walk
of all four sensor terms 3.44 / 1.25 m, 100 % and 3.01 / 1.08 m, 91 %; with the accelerometer
scale factors' alone 2.34 / 1.48 m, 78 % and 1.88 / 0.85 m, 90 % (the gyro terms' walks alone:
worse on both).
White noise (ARW, VRW) is left alone: a motionless span or the datasheet gives it well, and
scaling it changed nothing measurable (16x: coverage 46 % -> 43 %).

The search (:func:`choose_outage_scale`): the datasheet model (``alpha = 1``) stands unless
its start test fails, the start move's NIS ``sum d^2 / (P_p - P_s)`` outside the two-sided
95 % band of a chi-square of 3 degrees of freedom; then ``alpha`` steps by 4 in the failing
direction while the likelihood falls, within :data:`SCALE_BOUNDS`; the scale nearest 1 inside
the 95 % likelihood interval of that search is taken, and only where the best scale beats the
datasheet model by a likelihood-ratio test (:data:`LR_MIN`). A drop whose start test
passes costs no extra pass; one that fails, one to three.

Limits. The test sees an inconsistency between the start prior and the descent wherever it
arises: in the aircraft phase (first motion to exit) or in the start prior's own sigma as well
as in the outage, and answers each with the outage's in-run process. Measured on the accuracy
study (experiments/results/accuracy*.json): consumer coverage 82.7 -> 91.0 % (seeds 2000) and
83.2 -> 91.1 % (3000), but the consumer personnel vertical of seeds 1000 0.75 -> 1.13 m (one
drop 0.27 -> 1.52 m, its start test failing while its outage was right).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from .._estimation.multirate import SensorRandomWalk
from .._estimation.noise import BIAS_RW_INFLATION

#: Bounds on the scale (variance). Below: the datasheet's own instability, i.e. the bias walk's
#: inflation undone (``BIAS_RW_INFLATION``); never quieter than the datasheet. Above: 64 (the
#: bias walk 8x in density, 24x the datasheet's figure), where the outage holds little
#: information from the descent any more (measured on cds tactical seed 1000: the start test's
#: NIS falls from 2.8 to 0.1).
SCALE_BOUNDS = (1.0 / BIAS_RW_INFLATION**2, 64.0)
SCALE_STEP = 4.0  # factor between the scales tried
#: The start test's band: chi-square of 3 degrees of freedom, 2.5 % and 97.5 %.
START_TEST_BAND = (0.216, 9.348)
#: ``m2ll(1) - m2ll(alpha)`` needed to leave the datasheet model: chi-square of 1 degree of
#: freedom, 95 % (one scalar fitted).
LR_MIN = 3.84
#: Time over which the accelerometer scale-factor walk spreads each by its prior 1-sigma at
#: ``alpha = 2``, s (the bias instabilities' correlation time of ``NoiseSpec``).
SENSOR_WALK_TIME_S = 100.0
#: Shortest span from the filter's start to the first fix for the test to mean anything, s:
#: without an outage the fixes decide the start, not the outage model.
MIN_OUTAGE_S = 5.0


def scaled_noise(noise, prior_sigmas: np.ndarray, alpha: float):
    """``(noise, sensor_rw)``: the filter's noise model with its in-run error process scaled by
    ``alpha`` (module docstring). ``prior_sigmas``: (12,) the extra states' prior 1-sigmas
    (gyro scale, accel scale, gyro misalignment, accel misalignment; 3 each); (6,) for a
    21-state filter, () for 15 states (no walk)."""
    q = math.sqrt(alpha)
    scaled = noise._replace(
        gyro_bias_rw=noise.gyro_bias_rw * q, accel_bias_rw=noise.accel_bias_rw * q
    )
    walk = np.zeros(12)
    p = np.asarray(prior_sigmas, np.float64)
    if p.size >= 6:  # the accelerometer scale factors (EXTENDED_STATE 3:6)
        walk[3:6] = p[3:6] * math.sqrt(2.0 * max(alpha - 1.0, 0.0) / SENSOR_WALK_TIME_S)
    return scaled, SensorRandomWalk(*(jax.device_put(walk[3 * i : 3 * i + 3]) for i in range(4)))


def start_test(move_n: np.ndarray, prior_var: np.ndarray, smoothed_var: np.ndarray):
    """``(nis, m2ll)`` of the smoothed start's move from its prior (module docstring).

    Args:
        move_n: (3,) smoothed minus prior start position, m, NED.
        prior_var: (3,) the start prior's position variance, m^2.
        smoothed_var: (3,) the smoothed start's position variance, m^2.
    """
    d = np.asarray(move_n, np.float64)
    pp = np.asarray(prior_var, np.float64)
    spread = np.maximum(pp - np.asarray(smoothed_var, np.float64), 1e-6 * pp)
    nis = float(np.sum(d**2 / spread))
    return nis, float(nis + np.sum(np.log(pp**2 / spread)))


def choose_outage_scale(evaluate: Callable[[float], tuple[Any, float, float]], first):
    """The outage scale for one drop (module docstring).

    Args:
        evaluate: ``alpha -> (result, nis, m2ll)``: a filter and smoother pass with the scaled
            model and its start test.
        first: ``(result, nis, m2ll)`` of the datasheet model (``alpha = 1``).

    Returns:
        ``(result, alpha, info)``: the chosen pass, its scale and the summary's block.
    """
    result1, nis1, m2ll1 = first
    lo, hi = START_TEST_BAND
    # rounded: the summary's numbers, equal alone and in a campaign (whose batched first pass
    # differs in the last bits)
    trace = [{"scale": 1.0, "start_nis": _r(nis1), "m2ll": _r(m2ll1)}]
    info = {
        "source": "maximum likelihood of the start prior against the descent through the "
        "outage (smoothed start move), scale on the in-run sensor error process",
        "bounds": list(SCALE_BOUNDS),
        "trace": trace,
    }
    if not (math.isfinite(nis1) and math.isfinite(m2ll1)) or lo <= nis1 <= hi:
        return result1, 1.0, {**info, "scale": 1.0, "adapted": False}
    step = SCALE_STEP if nis1 > hi else 1.0 / SCALE_STEP
    passes = [(m2ll1, 1.0, result1)]
    alpha = 1.0
    while True:
        alpha = min(max(alpha * step, SCALE_BOUNDS[0]), SCALE_BOUNDS[1])
        if alpha == trace[-1]["scale"]:
            break
        result, nis, m2ll = evaluate(alpha)
        trace.append({"scale": alpha, "start_nis": _r(nis), "m2ll": _r(m2ll)})
        passes.append((m2ll, alpha, result))
        if not m2ll < min(p[0] for p in passes[:-1]):
            break
    best = min(p[0] for p in passes)
    if m2ll1 - best < LR_MIN:
        return result1, 1.0, {**info, "scale": 1.0, "adapted": False}
    # The likelihood over one drop's start is flat near its minimum (3 degrees of freedom):
    # the scale taken is the one nearest the datasheet model inside the 95 % likelihood
    # interval, the least adaptation the data asks for (measured: the grid's minimum at 16
    # where 4 was within 0.6 made the consumer vertical 0.3 -> 2.5 m on two drops).
    m2ll, alpha, result = next(p for p in passes if p[0] - best < LR_MIN)
    return result, alpha, {**info, "scale": alpha, "adapted": True}


def _r(x: float) -> float:
    return float(f"{x:.4g}")
