"""The real-time filter's answers to its innovations: the receiver's noise adapted as the fixes
arrive, and the recovery of a filter whose gate has shut.

``pdpas process`` tests a flight's innovations over the whole record and scales the receiver's
noise once (:func:`pdpas_jax._estimation.noise_id.measurement_noise_scale`), and lifts the gate
when most fixes were rejected (:func:`pdpas_jax.app._best.gate_failed`). A live filter has
neither the whole record nor a second pass; this module gives it the causal forms of both.

**The receiver's noise** (:class:`MeasurementAdapter`, Mehra 1970's innovation-based adaptation,
recursive; ``pdpas replay --adapt-noise``, off by default). For each measurement block
(position, velocity) the normalised innovation squared (NIS) of every fix is summed with
exponential forgetting (``FORGETTING`` per fix: a memory of ~50 fixes, 10 s at 5 Hz). With the
right noise the sum is chi-square with the summed degrees of freedom. Once the sum holds
``MIN_DOF`` of them and lies outside the two-sided ``Z``-quantiles (the batch test's 3 sigma),
the block's variance scale is multiplied by ``sum(nis) / sum(dof)``, at most doubled or halved
per test (``MAX_STEP``) and kept within ``[MIN_SCALE, MAX_SCALE]``, and the sums start again:
the NIS was computed with the current scale, so the product converges to the scale that makes
the innovations consistent. A fix's NIS enters clipped at its gate threshold, so one outlier
moves the scale no more than a fix just at the gate. The scale is raised only: a live filter
follows the receiver's slowly varying error, which therefore hardly shows in its innovations,
so a small NIS does not show the receiver to be better than it states (``pdpas process`` may
lower a flight's noise from the whole pass and its smoother; a live filter raising its
confidence from a few innovations would understate its sigma).

Measured (Dec 2026; ArduCopter 3.1 DataFlash logs of 2014, whose receiver states 0.1 m/s for
its velocity, replayed with the recovery below against ``pdpas process``'s smoothed solution):
with the adaptation the velocity fixes rejected fell from 833 of 1,500 to 56 and the horizontal
RMS from 3.49 to 1.11 m on one log, from 874 of 1,664 to 29 and from 5.10 to 1.67 m on another.
It is not the default because it cannot tell which block is wrong once the other has corrupted
the state: on NaveGo's synthetic flight (first 120 s) with its velocity sigma stated ten times
too small (0.005 m/s) it raised both blocks to their bound and ended 102 m RMS from truth,
against 7.9 m without it; with the fixes stamped 0.25 s late and the latency unstated, 59 m
against 10.3 m. With the stated noise right (NaveGo) it moved nothing.

**The recovery** (:func:`recovery_variances`). An INS that drifted further than its covariance
admits (a manoeuvre its attitude or biases were not ready for, a bridged dropout longer than
modelled) makes the chi-square gate reject every fix after it; the covariance then grows more
slowly than the error and the filter never takes a fix again. The ArduCopter log of 20:04,
before the recovery: from its takeoff on, 1,572 of 1,664 fixes rejected, 685 m RMS from the
smoothed solution and 1.8 km at the end; with it (once, at 33 s): 5.10 m RMS, 28 position
fixes rejected. Once ``RECOVER_FIXES`` position fixes in a row were rejected
over at least ``RECOVER_AFTER_S``, the position and velocity variances grow by four times the
last rejected fix's squared innovation (with its stated variance), so that the next fix passes
the gate at a NIS of about 1/4 and pulls the state back; the attitude variance grows by
``RECOVER_ATT_SIGMA_RAD`` squared, so the velocity fixes that follow correct the attitude that
made the drift. This is the autopilot EKFs' reset to GPS after a timeout, done through the
covariance so that the update weighs the fix and the state as usual.
"""

from __future__ import annotations

import math

import numpy as np

from .._estimation.noise_id import _chi2_quantile

FORGETTING = 0.98  # per fix: an effective memory of 1 / (1 - 0.98) = 50 fixes
MIN_DOF = 30  # measurement rows the sums must hold before a test (10 fixes of 3 rows)
Z = 3.0  # the two-sided test's standard-normal quantile (the batch test's)
MIN_SCALE, MAX_SCALE = 1.0, 100.0  # bounds of a block's variance scale: raised only (module doc)
MAX_STEP = 2.0  # at most a doubling (or halving) per test
RECOVER_FIXES = 5  # position fixes rejected in a row before the recovery
RECOVER_AFTER_S = 5.0  # s since the last position fix taken
RECOVER_ATT_SIGMA_RAD = math.radians(10.0)  # attitude sigma added by a recovery


class MeasurementAdapter:
    """Recursive variance scales of the receiver's position and velocity noise (module doc).

    ``scale``: (2,) variance factors on the stated ``[position, velocity]`` noise, 1 at the
    start; ``changes``: how many times each moved; ``history``: ``(t, position scale,
    velocity scale)`` after each chunk."""

    def __init__(self) -> None:
        self.scale = np.ones(2)
        self.changes = np.zeros(2, int)
        self._nis = np.zeros(2)
        self._dof = np.zeros(2)
        self.history: list[tuple[float, float, float]] = []

    def sigma_factor(self) -> np.ndarray:
        """(2,) factors on the stated sigmas (the square roots of `scale`)."""
        return np.sqrt(self.scale)

    def update(self, t: float, nis: np.ndarray, dof: np.ndarray, gate: np.ndarray) -> None:
        """Add one chunk's updates and test each block.

        Args:
            t: the chunk's last time, s (for `history`).
            nis: (n, 2) NIS of the chunk's rows, 0 where no fix (rejected fixes included).
            dof: (n, 2) measurement rows of each, 0 where no fix.
            gate: (4,) the gate's NIS threshold for 0..3 rows (``inf``: no gate).
        """
        nis, dof = np.asarray(nis, float), np.asarray(dof, int)
        for b in range(2):
            for k in np.flatnonzero(dof[:, b] > 0):
                d = dof[k, b]
                x = min(nis[k, b], gate[d]) if np.isfinite(gate[d]) else nis[k, b]
                self._nis[b] = FORGETTING * self._nis[b] + x
                self._dof[b] = FORGETTING * self._dof[b] + d
            total, n = self._nis[b], self._dof[b]
            if n < MIN_DOF:
                continue
            if not float(_chi2_quantile(n, -Z)) <= total <= float(_chi2_quantile(n, Z)):
                step = float(np.clip(total / n, 1.0 / MAX_STEP, MAX_STEP))
                new = float(np.clip(self.scale[b] * step, MIN_SCALE, MAX_SCALE))
                self.changes[b] += new != self.scale[b]
                self.scale[b] = new
                self._nis[b] = self._dof[b] = 0.0
        self.history.append((float(t), float(self.scale[0]), float(self.scale[1])))


def recovery_variances(dr_n, dv_n, pos_sigma, vel_sigma) -> np.ndarray:
    """(9,) variances added to the position, velocity and attitude error states by a recovery
    (module docstring) from the last rejected fix's position and velocity innovations
    (``dr_n``, ``dv_n``, (3,) m and m/s; NaN where the fix had none) and stated sigmas."""

    def grown(y, sigma):
        y = np.where(np.isfinite(y), y, 0.0)
        s = np.where(np.isfinite(sigma), sigma, 0.0)
        return 4.0 * (np.square(y) + np.square(s))

    return np.concatenate(
        [grown(dr_n, pos_sigma), grown(dv_n, vel_sigma), np.full(3, RECOVER_ATT_SIGMA_RAD**2)]
    )
