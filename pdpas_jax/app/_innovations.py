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
the innovations consistent. Where both blocks are too large at once (one outside its band,
the other above its expectation: the two sums restart together, so one crosses first), the
process noise's scale moves instead (the IMU noise model's variances, ``q_scale``): the
state, not the receiver, is then what the fixes disagree with (a coast that drifted, fixes
that lag their stamps). A fix's NIS enters clipped at its gate threshold, so one outlier
moves a scale no more than a fix just at the gate. The receiver's scales are raised only (the
process noise's may come back down to 1): a live filter follows the receiver's slowly
varying error, which therefore hardly shows in its innovations,
so a small NIS does not show the receiver to be better than it states (``pdpas process`` may
lower a flight's noise from the whole pass and its smoother; a live filter raising its
confidence from a few innovations would understate its sigma).

Measured (Dec 2026; replayed with the recovery below; horizontal RMS and fixes rejected):

* ArduCopter 3.1 DataFlash logs of 2014 (their receiver states 0.1 m/s for its velocity),
  against ``pdpas process``'s smoothed solution: 20:44, 3.49 m and 833 of 1,500 fixes
  rejected with the stated noise, 1.17 m and 66 with the adaptation; 20:04, 5.10 m and 874
  of 1,664, 1.45 m and 35.
* NaveGo's synthetic flight against truth: its velocity sigma stated ten times too small
  (first 120 s), 7.86 -> 7.06 m; its fixes stamped 0.25 s late and the latency unstated
  (300 s), 10.3 -> 6.39 m; as stated, 0.546 m either way.
* PX4 log 376, against the smoothed solution: 0.330 -> 0.360 m, no fix rejected either way.

Before the process-noise branch, the receiver's scales alone made the first two NaveGo cases
102 and 59 m (both blocks raised to their bound); it stays opt-in until more logs are seen.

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
    """Recursive variance scales of the receiver's position and velocity noise, and of the
    process noise where both blocks are inconsistent at once (module docstring).

    ``scale``: (2,) variance factors on the stated ``[position, velocity]`` noise;
    ``q_scale``: the factor on the IMU noise model's variances; all 1 at the start.
    ``changes``: how many times each of the three moved; ``history``: ``(t, position scale,
    velocity scale, process noise scale)`` after each chunk."""

    def __init__(self) -> None:
        self.scale = np.ones(2)
        self.q_scale = 1.0
        self.changes = np.zeros(3, int)
        self._nis = np.zeros(2)
        self._dof = np.zeros(2)
        self.history: list[tuple[float, float, float, float]] = []

    def sigma_factor(self) -> np.ndarray:
        """(2,) factors on the stated sigmas (the square roots of `scale`)."""
        return np.sqrt(self.scale)

    def _test(self, b: int) -> tuple[int, float]:
        """Block ``b``'s verdict ``(+1 | -1 | 0, sum(nis) / sum(dof))``: above, below or inside
        the band (0 also while the sums hold fewer than `MIN_DOF` rows)."""
        total, n = self._nis[b], self._dof[b]
        if n < MIN_DOF:
            return 0, 1.0
        if total > float(_chi2_quantile(n, Z)):
            return 1, total / n
        if total < float(_chi2_quantile(n, -Z)):
            return -1, total / n
        return 0, total / n

    def _moved(self, k: int, old: float, ratio: float) -> float:
        step = float(np.clip(ratio, 1.0 / MAX_STEP, MAX_STEP))
        new = float(np.clip(old * step, MIN_SCALE, MAX_SCALE))
        self.changes[k] += new != old
        return new

    def update(self, t: float, nis: np.ndarray, dof: np.ndarray, gate: np.ndarray) -> None:
        """Add one chunk's updates and test.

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
        (vp, rp), (vv, rv) = self._test(0), self._test(1)
        # both too large (one significantly, the other above its expectation): the process
        # model, not the receiver (the two sums restart together, so one crosses its band
        # first while the other is on its way)
        if (vp > 0 and rv > 1.0 and self._dof[1] >= MIN_DOF) or (
            vv > 0 and rp > 1.0 and self._dof[0] >= MIN_DOF
        ):
            self.q_scale = self._moved(2, self.q_scale, min(rp, rv))
            self._nis[:] = self._dof[:] = 0.0
        elif vp < 0 and vv < 0 and self.q_scale > MIN_SCALE:  # both small: that undone first
            self.q_scale = self._moved(2, self.q_scale, max(rp, rv))
            self._nis[:] = self._dof[:] = 0.0
        else:
            for b, (v, r) in enumerate(((vp, rp), (vv, rv))):
                if v != 0:
                    self.scale[b] = self._moved(b, self.scale[b], r)
                    self._nis[b] = self._dof[b] = 0.0
        self.history.append((float(t), *map(float, self.scale), self.q_scale))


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
