"""The operational estimator: the error-state EKF run as data arrive (issue 6, part 3).

A guided system needs its state while it flies, not after impact. :class:`RealtimeEstimator`
runs the same filter as the ``best`` method's forward pass (:func:`pdpas_jax.filter_step`, the
streaming form of :func:`pdpas_jax.ekf_filter`, so both are the same code) one chunk at a time:

* initialised at first motion from what is known *before* it: the stationary biases
  (:func:`pdpas_jax.app._pipeline.stationary_errors`) and the aircraft's 1553 state carried to the
  load station (:func:`pdpas_jax.app._pipeline.aircraft_initial_conditions`, i.e.
  :func:`calibration.aircraft_initial_state`), or GPS and levelling
  without a bus, with the pipeline's initial covariance;
* every call pads the chunk to one fixed length and fix capacity (padding rows masked), so
  the step compiles once for all chunks and all drops of one chunk length;
* GPS fixes are the payload receiver's only after exit (before it the receiver repeats the
  aircraft's re-broadcast). Exit is detected causally as the pipeline's detector defines it,
  the trailing 50 ms mean of ``|f|`` below 0.85 of its level before first motion, and fixes
  are used from 0.5 s after the detection (the pipeline uses 0.5 s after its exit);
* between fixes (exit, jamming) the filter coasts on the IMU and its covariance grows by the
  IMU noise model; a fix that arrives with a later time than the chunk's last sample is held
  for the next chunk, a fix older than the state is counted as late and dropped.

Reported sigma: the filter's, with the position sigma floored in quadrature at the per-fix
sigma (the median of the fixes applied so far; as stated, or as raised with ``adapt_noise``),
as the pipeline does: the receiver's error is correlated over minutes, which the filter's
white-noise measurement model cannot know, so after blending the position can be no better
than one fix.

Host work per chunk is NumPy on at most one chunk of data; the filter step is one compiled
XLA call, its output (one row per sample) copied back once.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._core.earth import geodetic_to_ned
from .._core.state import Imu, NavState
from .._data.fixes import fixes_from_drop, imu_from_drop, origin_of
from .._estimation.error_dynamics import ATT, VEL
from .._estimation.events import specific_force_g
from .._estimation.gps import GpsFixes, position_difference_n, sigma3
from .._estimation.step import FilterOutput, FilterState
from .._estimation.streaming import ImuChunk, filter_init, filter_step
from ._best import filter_initial_covariance
from ._flight import ALIGN_HOLD_S, flight_noise, gap_growth, heading_start, scale_noise
from ._innovations import (
    RECOVER_AFTER_S,
    RECOVER_FIXES,
    MeasurementAdapter,
    recovery_variances,
)
from ._prepare import flight_start_state, start_state
from ._records import PRE_ROLL_S, slice_imu
from ._sensor_model import noise_spec
from ._steps import StepLog

G0 = 9.80665  # m/s^2
EXIT_LEVEL = 0.85  # |f| below this fraction of its pre-motion level: the load left the ramp
EXIT_WINDOW_S = 0.05  # trailing mean of |f| (the event detector smooths over 50 ms)
GPS_AFTER_EXIT_S = 0.5  # payload fixes are used from this long after the detected exit
MAX_GPS_RATE_HZ = 10.0  # the fix capacity of a chunk is sized for this rate
# IMU samples a drop needs before its start to start from its aircraft phase; a record with
# fewer starts in motion and is started as a flight is
MIN_SAMPLES_BEFORE_START = 10
MAX_FIX_DELAY_S = 2.0  # s: the longest fix delay the real-time filter runs behind for

_TRACES = {"filter_step": 0}


def _counted_step(state: FilterState, imu_chunk: ImuChunk, gps_chunk: GpsFixes):
    _TRACES["filter_step"] += 1  # runs at trace time only: counts compilations
    return filter_step(state, imu_chunk, gps_chunk)


_filter_step_jit = jax.jit(_counted_step)


@jax.jit
def _ned_jit(lat_rad, lon_rad, h_m, origin):
    # One dispatch instead of dozens of eager ones on the per-chunk path.
    return geodetic_to_ned(lat_rad, lon_rad, h_m, (origin[0], origin[1], origin[2]))


def compilations() -> int:
    """How many times the streaming step has been traced (compiled) in this process."""
    return _TRACES["filter_step"]


class RealtimeOutput(NamedTuple):
    """The estimate after one :meth:`RealtimeEstimator.step` (host NumPy arrays)."""

    state: NavState  # at the chunk's last sample (scalars; q_nb (4,), v_n (3,) m/s NED);
    # with a fix delay, predicted there from the filter's state (see `horizon_t`)
    sigma: np.ndarray  # (15,) 1-sigma, order ERROR_STATE (position floored, see module doc)
    sigma_rpy: np.ndarray  # (3,) rad, 1-sigma of [roll, pitch, yaw]
    r_t: np.ndarray  # (3,) m, position in the drop's tangent plane (NED at the origin)
    gyro_bias: np.ndarray  # (3,) rad/s, body: total bias estimate (stationary + filter)
    accel_bias: np.ndarray  # (3,) m/s^2, body
    # (n,) every sample the filter processed in this call (sigma floored like ``sigma``):
    # the chunk's, or with a fix delay those up to the filter's horizon (None: none yet)
    rows: FilterOutput | None
    fixes_applied: int  # position updates applied in this chunk
    fixes_rejected: int  # fixes that failed the chi-square gate in this chunk
    since_fix_s: float  # s since the last applied position fix (inf before the first)
    exit_t: float | None  # s, detected exit (None while still in the aircraft)
    latency_s: float  # wall time of this call, s (host padding + compiled step + copy back)

    @property
    def coasting(self) -> bool:
        """No position fix within the last 1.5 s: the solution is the IMU's alone."""
        return self.since_fix_s > 1.5


class RealtimeEstimator:
    """Streaming error-state EKF with fixed chunk shapes (see the module docstring).

    Args:
        initial: nominal state at the start (the IMU, not the antenna), ``t`` on the drop clock.
        initial_cov: (15, 15) initial error covariance, float64.
        noise: :class:`pdpas_jax.NoiseSpec`.
        lever_arm_b: (3,) m, antenna relative to the IMU, body FRD.
        errors: known sensor errors (the stationary biases), removed from every increment.
        chunk_len: IMU samples per compiled step (a longer chunk is split into several).
        max_fixes: GPS fixes per compiled step (size it for the fastest receiver).
        origin: ``(lat_rad, lon_rad, h_m)`` of the tangent plane for ``r_t``.
        f_level_g: ``|f|`` before first motion, g (the exit detector's reference level).
        gps_from: use fixes after this time only; ``None``: from 0.5 s after the detected exit.
        gaps: bridged IMU spans ahead, ``(time of the last real sample before, (15,)
            variance)`` (:func:`gap_variances`).
        fix_delay_s: the fixes' delay behind their stamps, s (`step`).
        adapt_noise: scale the receiver's position and velocity noise by the innovations as
            the fixes arrive, raised only (:class:`._innovations.MeasurementAdapter`).

    Whatever ``adapt_noise`` says, once ``RECOVER_FIXES`` position fixes in a row were
    rejected over ``RECOVER_AFTER_S`` the covariance is grown so that the gate opens again
    (:func:`._innovations.recovery_variances`; :attr:`recoveries` lists when).

    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> import pdpas_jax as pj
    >>> sim = pj.simulate_drop("cds", "ideal", seed=1, duration="short")
    >>> est = RealtimeEstimator.from_drop(sim.drop, chunk_s=1.0)
    >>> imu, gps = replay_inputs(sim.drop, est)
    >>> out = est.step(*next(chunks_by_time(imu, gps, est.state_t, est.chunk_len)))
    >>> out.rows.sigma.shape[1], bool(out.sigma[0] > 0)
    (15, True)
    """

    def __init__(
        self,
        initial: NavState,
        initial_cov,
        noise,
        lever_arm_b=None,
        errors=None,
        *,
        chunk_len: int = 200,
        max_fixes: int = 12,
        origin: tuple[float, float, float] | None = None,
        f_level_g: float = 1.0,
        gps_from: float | None = None,
        gaps=(),
        fix_delay_s: float = 0.0,
        adapt_noise: bool = False,
    ):
        if chunk_len < 1 or max_fixes < 1:
            raise ValueError(f"chunk_len and max_fixes must be >= 1: {chunk_len}, {max_fixes}")
        if not (math.isfinite(fix_delay_s) and 0.0 <= fix_delay_s <= MAX_FIX_DELAY_S):
            raise ValueError(
                f"the fixes' delay must be 0..{MAX_FIX_DELAY_S:g} s, got {fix_delay_s!r}"
            )
        self._state = filter_init(
            initial, jnp.asarray(initial_cov), noise, lever_arm_b, errors=errors
        )
        # Strong float64 leaves throughout: a weakly typed leaf would be another cache key.
        self._state = jax.tree.map(
            lambda x: jnp.asarray(x, jnp.float64) if jnp.asarray(x).dtype.kind == "f" else x,
            self._state,
        )
        # The filter's arguments, for a batch run on the same data (ekf_filter(*args, ...)).
        self.filter_args = (initial, jnp.asarray(initial_cov), noise, lever_arm_b, errors)
        self.chunk_len = int(chunk_len)
        self.max_fixes = int(max_fixes)
        self.origin = origin or (float(initial.lat_rad), float(initial.lon_rad), float(initial.h_m))
        self._t = float(initial.t)  # the filter's state: its last sample processed
        self._t_in = self._t  # the last sample received
        self.fix_delay_s = float(fix_delay_s)
        self._held = (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))  # received, not run
        self._f_threshold = EXIT_LEVEL * float(f_level_g)
        self._f_tail = np.zeros(0)  # |f| (g) of the last samples, for the trailing mean
        self._dt_nominal: float | None = None
        self.exit_t: float | None = None
        self._gps_from = gps_from
        self._pending: GpsFixes | None = None  # fixes later than the last sample seen
        self._fix_sigmas: list[float] = []  # stated sigma of each applied fix (the floor)
        self._last_fix_t = -math.inf
        self.late_fixes = 0
        # bridged IMU spans ahead: (time of the last real sample before, (15,) variance)
        self._gaps = sorted((float(t), np.asarray(v, np.float64)) for t, v in gaps)
        self.gaps_inflated = 0
        self.kind = "drop"
        self.ready_t = float(initial.t)  # when a live run has its first output
        self.heading_held = True  # a flight's yaw bank held its heading (False: never did)
        # the receiver's noise raised by the innovations (adapt_noise; _innovations)
        self.noise_adapter = MeasurementAdapter() if adapt_noise else None
        self._noise0, self._q_applied = self._state.params.noise, 1.0
        self._gate = np.asarray(self._state.params.gate_chi2)
        self._rejected_run = 0  # position fixes rejected since the last one taken
        self._last_rejected = None  # (dr_n, dv_n, pos sigma, vel sigma) of the latest
        self.recoveries: list[float] = []  # times the gate was reopened (_innovations)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_drop(
        cls,
        drop,
        chunk_s: float = 1.0,
        max_gps_rate_hz: float = MAX_GPS_RATE_HZ,
        progress=None,
        gaps=(),
        fix_delay_s: float = 0.0,
        adapt_noise: bool = False,
    ) -> RealtimeEstimator:
        """Initialise from a drop's data up to first motion (the pipeline's IC functions).

        The state starts at the last IMU sample at or before ``first_motion - PRE_ROLL_S``,
        as :func:`pdpas_jax.app.process_drop` starts its filter; the IMU and GPS used to
        build it end there (the rigging offset without a stationary span uses the bus and
        tilt record's unaccelerated spans, which may lie later). A flight (``kind =
        "flight"``), or a record with no aircraft phase before its first motion (fewer than
        ``MIN_SAMPLES_BEFORE_START`` samples), starts as :func:`_from_flight` says.

        ``gaps``: the record's bridged IMU spans (:func:`pdpas_jax._data.gaps.bridge_gaps` of
        a logger's dropouts): the covariance grows by each span's measured bridge error
        (:func:`gap_variances`) as the state reaches it. ``fix_delay_s``: the fixes'
        latency behind their stamps (a flight log's receiver-to-logger delay, ``pdpas replay
        --gps-latency``): each is fused at its measurement time, the filter running that far
        behind the newest sample and its output predicted forward (`step`). ``adapt_noise``:
        raise the receiver's noise where the innovations show it understated
        (:mod:`._innovations`, ``pdpas replay --adapt-noise``).
        """
        s = drop.settings
        imu_all = imu_from_drop(drop)
        t_all = np.asarray(imu_all.t)
        t_start = max(float(t_all[0]), s.first_motion - PRE_ROLL_S)
        k0 = max(int(np.searchsorted(t_all, t_start, side="left")), 0)
        if s.kind == "flight" or k0 < MIN_SAMPLES_BEFORE_START:
            # a flight, or a record that starts in motion (no aircraft phase to start from)
            return cls._from_flight(
                drop, chunk_s, max_gps_rate_hz, progress, gaps, fix_delay_s=fix_delay_s,
                adapt_noise=adapt_noise,
            )  # fmt: skip
        t0 = float(t_all[k0])
        known = jax.tree.map(lambda x: x[: k0 + 1], imu_all)  # the data before the start
        log = StepLog(progress)
        # the same start as processing (_prepare.start_state), from the data up to t0 only
        errors, bias_sigma, _, ic = start_state(drop, known, t0, log)
        noise, _ = noise_spec(drop)
        cov0 = filter_initial_covariance(ic, bias_sigma)
        f_g = specific_force_g(np.asarray(known.t), np.asarray(known.dv_b))
        before = (np.asarray(known.t) > s.first_motion - 3.0) & (
            np.asarray(known.t) < s.first_motion - 1.0
        )
        f_level = float(np.median(f_g[before])) if before.any() else 1.0
        return cls._built(
            drop, ic, errors, cov0, noise, t_all, k0, chunk_s, max_gps_rate_hz, gaps,
            f_level_g=f_level, fix_delay_s=fix_delay_s, adapt_noise=adapt_noise,
        )  # fmt: skip

    @classmethod
    def _built(
        cls, drop, ic, errors, cov0, noise, t_all, k0, chunk_s, max_gps_rate_hz, gaps, **kw
    ) -> RealtimeEstimator:
        """The estimator from its start at ``t_all[k0]`` (``kw``: `__init__`'s)."""
        rate = 1.0 / float(np.median(np.diff(t_all)))
        const = errors._replace(
            gyro_bias=jnp.asarray(errors.gyro_bias, jnp.float64),
            accel_bias=jnp.asarray(errors.accel_bias, jnp.float64),
        )
        est = cls(
            ic.state._replace(t=jnp.float64(t_all[k0])),
            cov0,
            noise,
            jnp.asarray(drop.settings.gps_lever_arm_m, jnp.float64),
            const,
            chunk_len=max(1, int(round(chunk_s * rate))),
            max_fixes=int(math.ceil(chunk_s * max_gps_rate_hz)) + 2,
            origin=origin_of(drop),
            gaps=gap_variances(gaps),
            **kw,
        )
        est.initial_conditions = ic
        est.start_index = k0
        return est

    @classmethod
    def _from_flight(
        cls, drop, chunk_s, max_gps_rate_hz, progress, gaps, **kw
    ) -> RealtimeEstimator:
        """A flight's estimator: GPS used from the start (no aircraft phase, no exit), the
        start processing takes (:func:`_prepare.flight_start_state`: the heading found in
        flight by the yaw bank, carried back to the record's first sample by the gyros), the
        noise model filled from the record (:func:`_flight.flight_noise`).

        Causal: the heading is known once the bank has held it for ``ALIGN_HOLD_S``; a live
        estimator buffers its samples until then (:attr:`ready_t`) and starts from the first
        one. That time is found on the record, then the start (heading, biases, noise model)
        is computed again from the IMU and fixes up to it only: the bank is a forward filter
        whose state at a time depends on the samples before it alone, so nothing later is
        used. Where the bank never holds the heading, the record's smallest heading sigma is
        used and :attr:`ready_t` is the record's end (no live run would have aligned)."""
        s = drop.settings
        imu_all = jax.tree.map(np.asarray, imu_from_drop(drop))
        t_all = imu_all.t
        t0 = max(float(t_all[0]), float(s.first_motion))
        k0 = int(np.searchsorted(t_all, t0, side="left"))
        t0 = float(t_all[k0])
        whole = heading_start(drop, slice_imu(imu_all, t0))
        ready = float(t_all[-1])
        if whole.converged and whole.t_known is not None:
            ready = min(whole.t_known + ALIGN_HOLD_S, ready)
        known = slice_imu(imu_all, t0, ready)
        gps = drop.gps[drop.gps["t"] <= ready].reset_index(drop=True)
        known_drop = dataclasses.replace(drop, gps=gps)
        log = StepLog(progress)
        known_drop, _ = flight_noise(known_drop, known)
        _, ic, errors, bias_sigma, _ = flight_start_state(known_drop, known, log)
        noise, _ = noise_spec(known_drop)
        cov0 = filter_initial_covariance(ic, bias_sigma)
        est = cls._built(
            drop, ic, errors, cov0, noise, t_all, k0, chunk_s, max_gps_rate_hz, gaps,
            gps_from=-math.inf, **kw,
        )  # fmt: skip
        est.kind = "flight"
        est.ready_t = ready
        est.heading_held = bool(whole.converged)
        return est

    @property
    def state_t(self) -> float:
        """Time of the output state (the last sample received), s."""
        return self._t_in

    @property
    def horizon_t(self) -> float:
        """Time of the filter's own state (the last sample it processed), s: `state_t` less
        the fixes' delay (:attr:`fix_delay_s`), where one is stated."""
        return self._t

    @property
    def filter_state(self) -> FilterState:
        """The underlying :class:`pdpas_jax.FilterState` (on the device)."""
        return self._state

    # ------------------------------------------------------------------ streaming

    def _detect_exit(self, t: np.ndarray, dv_b: np.ndarray) -> None:
        if self.exit_t is not None or self._gps_from is not None or t.size == 0:
            return
        dt = np.diff(np.concatenate([[self._t], t]))
        if self._dt_nominal is None:
            self._dt_nominal = float(np.median(dt))
        f = np.linalg.norm(dv_b, axis=1) / np.where(dt > 0, dt, self._dt_nominal) / G0
        n = max(1, int(round(EXIT_WINDOW_S / self._dt_nominal)))
        tail = np.concatenate([self._f_tail, f])
        mean = np.convolve(tail, np.ones(n) / n, mode="valid")[-f.size :]
        ready = np.arange(self._f_tail.size, tail.size)[-mean.size :] >= n - 1
        low = np.flatnonzero(ready & (mean < self._f_threshold))
        if low.size:
            self.exit_t = float(t[-mean.size :][low[0]])
        self._f_tail = tail[-(n - 1) :] if n > 1 else np.zeros(0)

    def _gps_start(self) -> float:
        if self._gps_from is not None:
            return self._gps_from
        return math.inf if self.exit_t is None else self.exit_t + GPS_AFTER_EXIT_S

    def step(self, imu_chunk, gps_chunk: GpsFixes | None = None) -> RealtimeOutput:
        """Feed the samples and fixes that arrived since the last call.

        Args:
            imu_chunk: an :class:`pdpas_jax.Imu` of n samples after :attr:`state_t` (or an
                :class:`pdpas_jax.ImuChunk`, its valid rows), increments in body FRD; more
                than ``chunk_len`` samples run as several compiled steps.
            gps_chunk: fixes (any number, any order of arrival after the previous ones), on
                the IMU clock; ``None`` or empty: none arrived.

        Returns:
            :class:`RealtimeOutput` at the last sample.
        """
        t_wall = time.perf_counter()
        t = np.asarray(imu_chunk.t, np.float64)
        dth = np.asarray(imu_chunk.dtheta_b, np.float64)
        dv = np.asarray(imu_chunk.dv_b, np.float64)
        if isinstance(imu_chunk, ImuChunk):
            keep = np.asarray(imu_chunk.valid, bool)
            t, dth, dv = t[keep], dth[keep], dv[keep]
        if t.size == 0:
            raise ValueError("step: the IMU chunk holds no sample")
        if t[0] <= self._t_in or np.any(np.diff(t) <= 0):
            raise ValueError(
                f"step: IMU times must increase from the state time {self._t_in:.6f} s "
                f"(chunk starts at {t[0]:.6f} s)"
            )
        self._t_in = float(t[-1])
        fixes = self._collect_fixes(gps_chunk)
        # With a stated fix delay the filter runs that far behind the newest sample (the
        # samples after its horizon are held for the next call), so that a fix, fused at its
        # measurement time (stamp - delay), is never older than the filter's state; the
        # output is then predicted from the filter's state to the newest sample.
        t, dth, dv = (np.concatenate([h, x]) for h, x in zip(self._held, (t, dth, dv), strict=True))
        n_run = int(np.searchsorted(t, t[-1] - self.fix_delay_s + 1e-9, side="right"))
        self._held = (t[n_run:], dth[n_run:], dv[n_run:])
        t, dth, dv = t[:n_run], dth[:n_run], dv[:n_run]
        pieces = []
        a = 0
        while a < t.size:
            self._inflate_gaps()
            b = min(a + self.chunk_len, t.size)
            if self._gaps:  # a piece ends at the last real sample before a bridged span
                cut = int(np.searchsorted(t, self._gaps[0][0] - 1e-9, side="left")) + 1
                if a < cut < b:
                    b = cut
            self._detect_exit(t[a:b], dv[a:b])
            sel = (fixes.t > self._t) & (fixes.t <= t[b - 1]) & (fixes.t > self._gps_start())
            pieces.append(self._run(t[a:b], dth[a:b], dv[a:b], _take(fixes, sel)))
            a = b
        self._inflate_gaps()
        hold = fixes.t > self._t
        self._pending = _take(fixes, hold) if hold.any() else None
        rows = jax.tree.map(lambda *xs: np.concatenate(xs), *pieces) if pieces else None
        ahead = self._predict(*self._held) if self._held[0].size else None
        return self._output(rows, ahead, time.perf_counter() - t_wall)

    def _predict(self, t, dth, dv) -> FilterOutput:
        """The filter's state carried to the newest sample over the held ones (no fix, the
        state itself unchanged): the output predictor of a delayed-horizon filter."""
        state, pieces = self._state, []
        for a in range(0, t.size, self.chunk_len):
            b = min(a + self.chunk_len, t.size)
            state, out = _filter_step_jit(state, self._chunk(t[a:b], dth[a:b], dv[a:b]),
                                          self._padded(_empty_fixes()))  # fmt: skip
            pieces.append(jax.tree.map(lambda x, n=b - a: np.asarray(x)[:n], jax.device_get(out)))
        return jax.tree.map(lambda *xs: np.concatenate(xs), *pieces)

    def _chunk(self, t, dth, dv) -> ImuChunk:
        """``t, dth, dv`` padded to the compiled chunk length (padding rows masked)."""
        pad = self.chunk_len - t.size

        def padded(x, fill):
            return np.concatenate([x, np.full((pad,) + x.shape[1:], fill)])

        return ImuChunk(
            padded(t, t[-1]), padded(dth, 0.0), padded(dv, 0.0), np.arange(self.chunk_len) < t.size
        )

    def _padded(self, fixes: GpsFixes) -> GpsFixes:
        """``fixes`` padded with NaN rows to the compiled fix capacity."""
        m = self.max_fixes - fixes.t.size
        return GpsFixes(*(np.concatenate([x, np.full((m,) + x.shape[1:], np.nan)]) for x in fixes))

    def _inflate_gaps(self) -> None:
        """Grow the covariance by every bridged span the state has reached (its last real
        sample before the span is processed): the unknown motion inside the span enters as a
        random walk of the bridge's measured error, propagated by the filter across it."""
        while self._gaps and self._gaps[0][0] <= self._t + 1e-9:
            _, var = self._gaps.pop(0)
            cov = self._state.cov + jnp.diag(jnp.asarray(var))
            self._state = self._state._replace(cov=cov)
            self.gaps_inflated += 1

    def _collect_fixes(self, gps_chunk: GpsFixes | None) -> GpsFixes:
        if gps_chunk is not None and self.fix_delay_s and len(gps_chunk.t):
            # the fixes' measurement times (the pending ones were moved when they arrived)
            gps_chunk = _as_fixes(gps_chunk)
            gps_chunk = gps_chunk._replace(t=np.asarray(gps_chunk.t) - self.fix_delay_s)
        parts = [p for p in (self._pending, gps_chunk) if p is not None]
        if not parts:
            return _empty_fixes()
        fixes = (
            jax.tree.map(lambda *xs: np.concatenate(xs), *(_as_fixes(p) for p in parts if len(p.t)))
            if any(len(p.t) for p in parts)
            else _empty_fixes()
        )
        finite = np.isfinite(fixes.t)
        late = finite & (fixes.t <= self._t)
        self.late_fixes += int(late.sum())
        return _take(fixes, finite & ~late)

    def _run(self, t, dth, dv, fixes: GpsFixes) -> FilterOutput:
        n = t.size
        if fixes.t.size > self.max_fixes:
            # More fixes than the compiled capacity (a faster receiver than sized for): keep
            # the latest, one per IMU interval as the filter requires.
            fixes = _take(fixes, np.arange(fixes.t.size) >= fixes.t.size - self.max_fixes)
        if self.noise_adapter is not None:
            f_pos, f_vel = self.noise_adapter.sigma_factor()
            fixes = fixes._replace(
                pos_sigma_m=fixes.pos_sigma_m * f_pos, vel_sigma_m_s=fixes.vel_sigma_m_s * f_vel
            )
        chunk = self._chunk(t, dth, dv)
        self._state, out = _filter_step_jit(self._state, chunk, self._padded(fixes))
        out = jax.device_get(out)
        self._t = float(t[-1])
        rows = jax.tree.map(lambda x: np.asarray(x)[:n], out)
        upd = rows.updates
        applied = upd.applied[:, 0]
        # The row each fix landed on (the interval (t[k-1], t[k]] that holds it).
        k = np.minimum(np.searchsorted(t, fixes.t, side="left"), n - 1)
        if applied.any():
            self._last_fix_t = float(rows.nav.t[np.flatnonzero(applied)[-1]])
            used = applied[k]
            self._fix_sigmas.extend(np.median(fixes.pos_sigma_m[used], axis=1).tolist())
        self._count_rejections(rows, fixes, k)
        if self.noise_adapter is not None:
            self.noise_adapter.update(self._t, upd.nis, upd.dof, self._gate)
            q = self.noise_adapter.q_scale
            if q != self._q_applied:  # the process noise's scale moved: into the filter
                params = self._state.params._replace(noise=scale_noise(self._noise0, q))
                self._state = self._state._replace(params=params)
                self._q_applied = q
        return rows

    def _count_rejections(self, rows: FilterOutput, fixes: GpsFixes, k: np.ndarray) -> None:
        """Track the position fixes rejected in a row; reopen the gate where they are too
        many for too long (:func:`._innovations.recovery_variances`)."""
        upd = rows.updates
        latest = None
        for j in np.argsort(fixes.t, kind="stable"):
            if upd.applied[k[j], 0]:
                self._rejected_run = 0
            elif upd.rejected[k[j], 0]:
                self._rejected_run += 1
                latest = j
        if latest is not None:  # the latest rejected fix against the state it was tested on
            j, row = latest, k[latest]
            nav = jax.tree.map(lambda x: x[row], rows.nav)
            llh = np.array([fixes.lat_rad[j], fixes.lon_rad[j], fixes.h_m[j]])
            dr = np.asarray(position_difference_n(llh, nav.lat_rad, nav.lon_rad, nav.h_m))
            self._last_rejected = (
                dr, fixes.v_n[j] - nav.v_n, fixes.pos_sigma_m[j], fixes.vel_sigma_m_s[j]
            )
        if (
            self._rejected_run >= RECOVER_FIXES
            and self._t - self._last_fix_t >= RECOVER_AFTER_S
            and self._last_rejected is not None
        ):
            var = recovery_variances(*self._last_rejected)
            cov = self._state.cov.at[:9, :9].add(jnp.diag(jnp.asarray(var)))
            self._state = self._state._replace(cov=cov)
            self.recoveries.append(self._t)
            self._rejected_run = 0

    def _output(self, rows, ahead, latency: float) -> RealtimeOutput:
        """The output at the newest sample: the last filtered row, or the prediction to it
        (``ahead``) where the filter runs behind; ``rows``: the samples filtered this call
        (None: none yet)."""
        floor = float(np.median(self._fix_sigmas)) if self._fix_sigmas else 0.0

        def floored(r):
            sigma = r.sigma.copy()
            sigma[:, 0:3] = np.hypot(sigma[:, 0:3], floor)
            return r._replace(sigma=sigma)

        rows = floored(rows) if rows is not None else None
        out = floored(ahead) if ahead is not None else rows
        last = jax.tree.map(lambda x: x[-1], out.nav)
        r_t = np.asarray(_ned_jit(last.lat_rad, last.lon_rad, last.h_m, np.asarray(self.origin)))
        upd = rows.updates if rows is not None else None
        return RealtimeOutput(
            state=last,
            sigma=out.sigma[-1],
            sigma_rpy=out.sigma_rpy[-1],
            r_t=r_t,
            gyro_bias=out.gyro_bias[-1],
            accel_bias=out.accel_bias[-1],
            rows=rows,
            fixes_applied=0 if upd is None else int(upd.applied[:, 0].sum()),
            fixes_rejected=0 if upd is None else int(upd.rejected.any(axis=1).sum()),
            since_fix_s=float(last.t - self._last_fix_t),
            exit_t=self.exit_t,
            latency_s=latency,
        )


# ----------------------------------------------------------------------------- host helpers


def gap_variances(gaps) -> list[tuple[float, np.ndarray]]:
    """``(t_start, (15,) variance)`` of each bridged IMU span that is not small: the totals
    of the batch filter's extra process noise over it (:func:`_flight.gap_process_noise`),
    the bridge's attitude error (tilt and yaw) and velocity-increment error."""
    out = []
    for g in gaps:
        if g.small or g.length_s <= 0:
            continue
        var = np.zeros(15)
        var[ATT] = np.asarray(gap_growth(g)["att_rad"]) ** 2
        var[VEL] = float(np.max(g.sigma_dv_m_s)) ** 2
        out.append((float(g.t_start), var))
    return out


def _as_fixes(g: GpsFixes) -> GpsFixes:
    m = np.asarray(g.t).shape[0]

    def sig3(x):
        return np.array(sigma3(x, m))

    return GpsFixes(
        np.asarray(g.t, np.float64),
        np.asarray(g.lat_rad, np.float64),
        np.asarray(g.lon_rad, np.float64),
        np.asarray(g.h_m, np.float64),
        np.asarray(g.v_n, np.float64).reshape(m, 3),
        sig3(g.pos_sigma_m),
        sig3(g.vel_sigma_m_s),
    )


def _empty_fixes() -> GpsFixes:
    z, z3 = np.zeros(0), np.zeros((0, 3))
    return GpsFixes(z, z, z, z, z3, z3, z3)


def _take(g: GpsFixes, sel: np.ndarray) -> GpsFixes:
    return GpsFixes(*(np.asarray(x)[sel] for x in g))


def replay_inputs(drop, est: RealtimeEstimator) -> tuple[Imu, GpsFixes]:
    """A recorded drop's IMU (increments, NumPy) and all its GPS fixes, for replaying."""
    imu = jax.tree.map(np.asarray, imu_from_drop(drop))
    fixes = jax.tree.map(np.asarray, fixes_from_drop(drop))
    return imu, fixes


def chunks_by_time(imu: Imu, gps: GpsFixes, t_from: float, length: int):
    """Yield ``(imu, fixes)`` as a live feed would deliver them: packets of ``length`` samples
    after ``t_from``, each with the fixes time-stamped within its span ``(t[a-1], t[b-1]]``."""
    t = np.asarray(imu.t)
    dth, dv = np.asarray(imu.dtheta_b), np.asarray(imu.dv_b)
    gt = np.asarray(gps.t)
    start = int(np.searchsorted(t, t_from, side="right"))
    for a in range(start, t.size, length):
        b = min(a + length, t.size)
        gsel = (gt > t[a - 1]) & (gt <= t[b - 1])
        yield Imu(t[a:b], dth[a:b], dv[a:b]), GpsFixes(*(np.asarray(x)[gsel] for x in gps))


# ----------------------------------------------------------------------------- replay


def replay(est: RealtimeEstimator, imu: Imu, gps: GpsFixes, realtime: bool = False, on_chunk=None):
    """Feed a recording through the estimator chunk by chunk; returns the list of outputs.

    With ``realtime`` each chunk is handed over when its last sample would have arrived on a
    live feed (the recording's clock against the wall clock from the first chunk on).
    """
    outs = []
    wall0, t_first = time.perf_counter(), est.state_t
    for imu_c, gps_c in chunks_by_time(imu, gps, est.state_t, est.chunk_len):
        if realtime:
            wait = (float(imu_c.t[-1]) - t_first) - (time.perf_counter() - wall0)
            if wait > 0:
                time.sleep(wait)
        outs.append(est.step(imu_c, gps_c))
        if on_chunk is not None:
            on_chunk(outs[-1])
    return outs


def latency_table(outs: list[RealtimeOutput], chunk_s: float) -> dict:
    """Per-chunk latency: the first (compiling) chunk, then median, p95 and max of the rest."""
    lat = np.array([o.latency_s for o in outs])
    rest = lat[1:] if lat.size > 1 else lat
    med = float(np.median(rest))
    return {
        "chunks": int(lat.size),
        "chunk_s": float(chunk_s),
        "first_chunk_s": float(lat[0]),
        "median_s": med,
        "p95_s": float(np.percentile(rest, 95)),
        "max_s": float(rest.max()),
        "realtime_factor": float(chunk_s / med) if med > 0 else math.inf,
    }


def errors_against_truth(est: RealtimeEstimator, outs: list[RealtimeOutput], truth) -> dict:
    """Horizontal and vertical error of the real-time track against a truth table, by the
    estimator's own phase (in the aircraft, coasting, GPS), and the 3-sigma coverage."""
    from .._core.earth import geodetic_to_ned

    filtered = [o.rows for o in outs if o.rows is not None]
    rows = jax.tree.map(lambda *xs: np.concatenate(xs), *filtered)
    t = rows.nav.t
    tt = truth["t"].to_numpy()
    ref = np.stack([np.interp(t, tt, truth[c].to_numpy()) for c in ("n", "e", "d")], axis=1)
    r = np.asarray(geodetic_to_ned(rows.nav.lat_rad, rows.nav.lon_rad, rows.nav.h_m, est.origin))
    err = r - ref
    applied = rows.updates.applied[:, 0]
    last_fix = np.maximum.accumulate(np.where(applied, t, -np.inf))
    exit_t = est.exit_t if est.exit_t is not None else math.inf
    if est.kind == "flight":
        exit_t = -math.inf  # no aircraft phase
    phase = np.where(t <= exit_t, "aircraft", np.where(t - last_fix > 1.5, "coasting", "gps"))
    out = {}
    for name in ("aircraft", "coasting", "gps", "all"):
        sel = np.ones(t.size, bool) if name == "all" else phase == name
        if not sel.any():
            continue
        h = np.hypot(err[sel, 0], err[sel, 1])
        z = np.abs(err[sel, :3]) / rows.sigma[sel, :3]
        out[name] = {
            "samples": int(sel.sum()),
            "horiz_rms_m": float(np.sqrt(np.mean(h**2))),
            "horiz_max_m": float(h.max()),
            "vert_rms_m": float(np.sqrt(np.mean(err[sel, 2] ** 2))),
            "within_3sigma_n": float(np.mean(z[:, 0] <= 3.0)),
            "within_3sigma_e": float(np.mean(z[:, 1] <= 3.0)),
            "within_3sigma_d": float(np.mean(z[:, 2] <= 3.0)),
        }
    return out


def replay_command(args) -> int:
    """``pdpas replay DROP [--chunk-s 1.0] [--realtime]``."""
    from .._data.gaps import bridge_gaps
    from .._data.io import load_drop
    from ._prepare import bridge_gaps_spans

    # As `pdpas process`: a flight's logger dropouts (a recording's gaps, not the live feed's)
    # are bridged up to 10 s (longer: an error naming the row); a drop keeps its rule (gaps
    # are an error, or filled up to 1 s with --repair).
    drop = load_drop(args.drop, repair=args.repair, allow_gaps=True)
    if drop.settings.kind == "drop" and len(bridge_gaps_spans(drop)):
        drop = load_drop(args.drop, repair=args.repair)
    drop, gaps = bridge_gaps(drop)
    print(f"pdpas replay {args.drop}: chunks of {args.chunk_s:g} s", flush=True)
    bridged = [g for g in gaps if not g.small]
    if bridged:
        print(
            f"  {len(bridged)} IMU dropouts bridged ({sum(g.length_s for g in bridged):.2f} s in "
            "all): the covariance grows by each bridge's error",
            flush=True,
        )
    t0 = time.perf_counter()
    delay = float(getattr(args, "gps_latency", 0.0) or 0.0)
    est = RealtimeEstimator.from_drop(
        drop, chunk_s=args.chunk_s, gaps=gaps, fix_delay_s=delay,
        adapt_noise=bool(getattr(args, "adapt_noise", False)),
    )  # fmt: skip
    print(
        f"  initialised at t = {est.state_t:.3f} s from {est.initial_conditions.source} "
        f"in {time.perf_counter() - t0:.2f} s ({est.chunk_len} samples, "
        f"{est.max_fixes} fixes per step)",
        flush=True,
    )
    if delay:
        print(
            f"  fixes fused at their measurement times (stamp - {delay:g} s): the filter runs "
            f"{delay:g} s behind the newest sample, its output predicted forward to it",
            flush=True,
        )
    if est.kind == "flight" and est.heading_held:
        print(
            f"  flight: GPS from the start; the heading known at t = {est.ready_t:.2f} s "
            f"({est.ready_t - est.state_t:.1f} s of samples buffered until then, as a live run "
            "would)",
            flush=True,
        )
    elif est.kind == "flight":
        print(
            "  flight: GPS from the start; the yaw bank never held the heading: its smallest "
            "sigma over the whole record is used (no live run would have aligned)",
            flush=True,
        )
    imu, gps = replay_inputs(drop, est)
    outs = replay(est, imu, gps, realtime=args.realtime)
    if not outs:
        print("no IMU samples after the start: nothing to replay")
        return 0
    lat = latency_table(outs, args.chunk_s)
    last = outs[-1]
    exit_t = est.exit_t if est.exit_t is None else round(est.exit_t, 3)
    exit_s = "" if est.kind == "flight" else f"exit detected at {exit_t} s; "
    print(
        f"  {exit_s}"
        f"{sum(o.fixes_applied for o in outs)} fixes applied, "
        f"{sum(o.fixes_rejected for o in outs)} rejected, {est.late_fixes} late; "
        f"compilations: {compilations()}"
    )
    if est.noise_adapter is not None:
        pos, vel = est.noise_adapter.sigma_factor()
        q = est.noise_adapter.q_scale
        print(
            f"  receiver noise adapted to the innovations: sigma x {pos:.2f} (position), "
            f"x {vel:.2f} (velocity) at the end; process noise variance x {q:.3g}"
        )
    elif any(o.rows is not None for o in outs):
        offered = np.concatenate([o.rows.updates.dof for o in outs if o.rows is not None]) > 0
        rejected = np.concatenate([o.rows.updates.rejected for o in outs if o.rows is not None])
        for b, name in enumerate(("position", "velocity")):
            if offered[:, b].sum() >= 50 and rejected[:, b].sum() > 0.05 * offered[:, b].sum():
                lag = (
                    "" if est.kind != "flight" or delay else
                    "; or the fixes lag their stamps: --gps-latency S (pdpas process estimates "
                    "it from the whole record)"
                )  # fmt: skip
                print(
                    f"  {int(rejected[:, b].sum())} of {int(offered[:, b].sum())} {name} fixes "
                    f"rejected: the receiver's stated {name} noise may be too small "
                    f"(--adapt-noise raises it where the innovations show it){lag}"
                )
    for t in est.recoveries:
        print(
            f"  t = {t:.2f} s: {RECOVER_FIXES} position fixes rejected in a row over "
            f"{RECOVER_AFTER_S:g} s: covariance grown, the gate reopened"
        )
    print("\nlatency per chunk (ms)   first   median      p95      max   real-time factor")
    print(
        f"  {lat['chunks']:5d} chunks       {lat['first_chunk_s'] * 1e3:8.1f} "
        f"{lat['median_s'] * 1e3:8.2f} {lat['p95_s'] * 1e3:8.2f} {lat['max_s'] * 1e3:8.2f}"
        f"   {lat['realtime_factor']:10.0f}x"
    )
    print(
        f"final state t = {float(last.state.t):.2f} s: r_t = {np.round(last.r_t, 2).tolist()} m, "
        f"sigma n/e/d = {np.round(last.sigma[:3], 2).tolist()} m"
    )
    if drop.truth is None:
        print("no truth.csv: no error table")
        return 0
    table = errors_against_truth(est, outs, drop.truth)
    print("\nphase       samples  horiz RMS m  horiz max m  vert RMS m  within 3 sigma n / e / d")
    for name, q in table.items():
        print(
            f"{name:10s} {q['samples']:8d} {q['horiz_rms_m']:12.2f} {q['horiz_max_m']:12.2f} "
            f"{q['vert_rms_m']:11.2f}   {q['within_3sigma_n']:.3f} / {q['within_3sigma_e']:.3f} "
            f"/ {q['within_3sigma_d']:.3f}"
        )
    return 0
