"""``pdpas refit``: rapid Euler-IC re-fits over chosen windows (PDPAS paper, section IV.D).

The paper's analyst re-ran the Euler initial-condition fit (roll, pitch, yaw and velocity at a
window's first sample, fitted to the window's GPS velocities) by hand, one window at a time,
with MATLAB's ``fminunc``. This is that loop as an interactive tool:

1. the drop is prepared as ``pdpas process`` does (:func:`~pdpas_jax.app._pipeline.prepare_drop`:
   IMU increments, events, stationary biases, initial conditions from the aircraft); with
   ``--sensor-errors best`` (the default) the best method is run once and its smoothed sensor
   errors correct every increment (:func:`corrected_by_track`); a forward INS is run from the
   initial condition; a flight's logger dropouts are bridged as ``pdpas process`` bridges
   them (up to 10 s), and the refit then uses the stationary biases (PX4 log 376: 28 fits
   over 140 s, yaw 1.55 deg median from the best method's, before this an "IMU gap" error);
2. the windows ``[t, t + every]`` for ``t = T0, T0 + every, ...`` below ``T1`` are fitted in
   order, each from a warm start: the previous window's fitted state carried through its
   window by the INS, with the position reset to the window's first GPS fix (lever arm
   removed) and the velocity to that fix's velocity, as the paper method does. A window with
   fewer than ``MIN_FIXES`` fixes is not fitted; the INS coasts through it. When ``T0`` lies
   after GPS acquisition the chain is first run (not reported) from the first window after
   acquisition on the same grid, so that the first reported guess is a warm one;
3. every window is padded to one shape (``every`` seconds of IMU samples, a fixed number of
   fix slots), so the fit (Levenberg-Marquardt over ``jacfwd`` of the strapdown, with the
   window's forward run) is compiled once, ahead of time, and every later fit is a call of
   the compiled executable.

Chained prior (the default; ``--no-chain``: every window from the wide prior ``PRIOR_RPY_DEG``
alone, as the paper's loop and the paper method). A window's angles are known before its fit
from the windows before it: the warm start is the previous fit carried through its window by
the INS, and its error is the previous fit's own error (1-sigma ``sigma_rpy_fit_deg``) grown by
what the corrected gyro can still get wrong over the window (:func:`chained_prior`: the gyro
bias sigma times the window's length, and the scale-factor and misalignment sigmas times the
angle the body turned). That is the next fit's prior, so the angles' information accumulates
over the windows as in a filter: a window of straight descent, which shows no yaw by itself,
keeps the yaw the turns before it showed. Simulated canopy descents (``bench_refit.py``, 6 s
windows): the worst yaw error of a tactical unit 4.55 -> 1.07 deg, a consumer unit 3.07 ->
1.81 deg (the worst of the fits that report yaw known: 1.26 -> 0.74 and 1.63 -> 1.31 deg),
the tactical yaw errors within 2 of their sigma 100 -> 96 %. A window whose data disagree with
the chained prior (:func:`chain_disagrees`: the chi-square of the three angles' moves against
the spread that prior and data allow, over ``CHAIN_BREAK_CHI2``, p = 0.001) is fitted again
from the wide prior (``chain_broken`` in the JSON): a wrong chain does not outlive one window.
On a real ArduCopter 3.1 log (50 Hz consumer MEMS, slow flight; 10 s windows) 10 of 24 fits
broke the chain, and the yaw was 5.1 deg (median) from the best method's smoothed yaw against
9.6 deg unchained. The sensor corrections' part of the sigma is the same error in every window
and is not reduced (added in quadrature, as below). With the chain, ``yaw_observable`` says
the yaw is known (its whole sigma under 1 deg), from this window or the ones before. A window
without a fit (too few fixes) restarts the chain from the wide prior.

Sigma: the fit's own 1-sigma (Gauss-Newton, ``calibration.fit_euler_ic``: the GPS velocity
noise) and, in quadrature, the uncertainty of the sensor corrections it applied: the first-order
sensitivity of the fitted angles to constant errors of the biases, scale factors, triad
rotations and the (uncorrected) symmetric misalignment (:func:`correction_sensitivity`, from the
INS error equations along the fitted run) times their sigmas (the best method's smoothed sigmas
at the window start, :func:`best_with_sigmas`; the datasheet class's prior for what no method
estimates; with ``--sensor-errors stationary`` the stationary biases' sigmas and the priors).
Yaw follows a rotation of the gyro triad about the vertical nearly 1:1, so on consumer units
(10 mrad misalignments) the corrections' part is as large as the fit's own.

Output: a table of roll, pitch, yaw at each window start with their 1-sigma and the fit's wall
time; ``--json`` writes ``{"fits": [{"t0", "t1", "rpy_deg", "sigma_rpy_deg", "ms", "cpu_ms",
...}]}`` (``sigma_rpy_fit_deg`` the fit's own part, ``sigma_rpy_corrections_deg`` the parts
of the correction groups; ``ms`` the
fit's wall time, ``cpu_ms`` its CPU time over all threads: on a loaded machine the wall time
counts the wait for a core; times on the drop's
clock, like ``trajectory.csv``); ``--plot`` a figure of the fitted angles with their sigmas
against the truth (or KTM attitude) where the drop has one, and the refit chain's INS run.
"""

from __future__ import annotations

import argparse
import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import calibration as cal
import pdpas_jax as pj

from .._core.errors import DropError
from .._core.mechanize import MECHANIZE_BLOCK_SECONDS, auto_block_size
from .._data.gaps import bridge_gaps
from . import _executables
from ._paper import mechanize
from ._prepare import bridge_gaps_spans, prepare_drop
from ._records import PRE_ROLL_S, pad_imu, slice_imu
from ._sensor_model import sensor_prior
from ._steps import StepLog

DEG = np.pi / 180.0
MIN_FIXES = 3  # fixes a window needs to be fitted
CHAIN_BREAK_CHI2 = 16.27  # chi-square of 3 angles at p = 0.001: a fit against its chained prior
FIX_SLOTS_PER_S = 12.0  # padded fix slots per second of window (10 Hz receivers and margin)
DEFAULT_EVERY_S = 5.0  # the paper's update interval
PRIOR_RPY_DEG = (5.0, 5.0, 10.0)  # prior sigma about the warm start (as the paper method)
PRIOR_V_M_S = (5.0, 5.0, 5.0)


def parse_window(text: str) -> tuple[float, float]:
    """``"T0:T1"`` -> ``(T0, T1)`` in seconds on the drop's clock.

    Raises:
        DropError: unparsable, non-finite or ``T1 <= T0``.
    """
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        t0, t1 = float(parts[0]), float(parts[1])
    except ValueError:
        msg = f"--window must be T0:T1 (seconds on the drop's clock), got {text!r}"
        raise DropError(msg) from None
    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise DropError(f"--window times must be finite, got {text!r}")
    if not t1 > t0:
        raise DropError(f"--window needs T1 > T0, got {text!r}")
    return t0, t1


@dataclass
class RefitResult:
    """Result of :func:`refit_drop` (times relative to the drop epoch unless named ``_abs``)."""

    fits: list[dict]  # one per reported window (see the module docstring)
    lead_in: int  # unreported warm-up fits before T0
    compiles: int  # ahead-of-time compilations of the window fit (1 per window shape)
    compile_s: float  # seconds spent compiling
    window_samples: int  # IMU samples per (padded) window
    fix_slots: int  # padded fixes per window
    chain_t: np.ndarray  # (K,) s, the refit chain's INS run (relative)
    chain_rpy_deg: np.ndarray  # (K, 3)
    info: dict = field(default_factory=dict)
    # (EulerProblem, sigma of the corrections (24,)) of every fitted reported window, in order
    problems: list = field(default_factory=list)


def _fit_and_run(problem, sigma_c, config):
    """One window: the Euler-IC fit, the INS re-run from its start, the corrections' share of
    its covariance."""
    fit = cal.solve_euler_ic(problem, config)
    imu_c = pj.correct_imu(problem.imu, problem.errors)
    run = pj.strapdown(
        fit.initial,
        imu_c,
        method=config.method,
        block_size=config.block_size,
        iterations=config.picard_iterations,
    )
    return fit, run, correction_covariance(fit, problem, imu_c, run, sigma_c)


_fit_and_run_jit = jax.jit(
    _fit_and_run, static_argnames=("config",), compiler_options=pj.COMPILER_OPTIONS
)


class _Compiled:
    """The window fit compiled once per window shape (counts its compilations)."""

    def __init__(self, config: cal.EulerFitConfig):
        self.config = config
        self.cache: dict = {}
        self.compiles = 0
        self.compile_s = 0.0

    def compile(self, problem, sigma_c):
        """The executable for ``problem``'s shape (compiled on first sight)."""
        key = (
            jax.tree.structure(problem),
            tuple((x.shape, x.dtype) for x in jax.tree.leaves(problem)),
        )
        exe = self.cache.get(key)
        if exe is None:
            t0 = time.perf_counter()
            # a stored executable when the cache holds one (a warm process neither traces nor
            # lowers the fit: 3.5 -> 0.3 s), else compiled and stored
            exe = _executables.compiled(
                "refit_window", _fit_and_run_jit, problem, sigma_c, config=self.config
            )
            self.compile_s += time.perf_counter() - t0
            self.compiles += 1
            self.cache[key] = exe
        return exe


# Errors of the applied corrections whose uncertainty the fit's sigma takes up: gyro, accel
# biases (3 + 3), scale factors (3 + 3), triad rotations (3 + 3: the antisymmetric part of the
# misalignment, which the best method estimates) and the symmetric part of the misalignment
# (3 + 3: yz, xz, xy; no method estimates it, so its sigma is the datasheet class's prior).
N_CORRECTIONS = 24
N_ESTIMATED = 18  # the first 18: the best method's smoothed sensor-error states, in its order
CORRECTION_GROUPS = {
    "bias": slice(0, 6),
    "scale": slice(6, 12),
    "misalignment": slice(12, 18),
    "symmetric_misalignment": slice(18, 24),
}


def perturbed_imu(imu: pj.Imu, p) -> pj.Imu:
    """Corrected increments ``imu`` corrected once more by the small errors ``p`` (24,) of
    the applied corrections, to first order in the filter's sensor model
    (:func:`corrected_by_track`): ``p = [b_g, b_a, s_g, s_a, mu_g, mu_a]`` (rad/s, m/s^2,
    dimensionless, rad), each a constant over the window, and ``p[18:24]`` the symmetric
    misalignments ``[q_g, q_a]`` (rad; ``Q(q)`` symmetric, zero diagonal,
    ``Q[1, 2] = q[0]``, ``Q[0, 2] = q[1]``, ``Q[0, 1] = q[2]``)::

        x' = x - b dt - s * x - mu x x - Q(q) x
    """
    t = imu.t
    dt = jnp.diff(t)
    dt = jnp.concatenate([dt[:1], dt])[:, None]
    out = []
    for x, k in ((imu.dtheta_b, 0), (imu.dv_b, 3)):
        b, s, mu, q = p[k : k + 3], p[6 + k : 9 + k], p[12 + k : 15 + k], p[18 + k : 21 + k]
        out.append(x - b[None, :] * dt - s[None, :] * x - jnp.cross(mu[None, :], x) - x @ _sym(q))
    return pj.Imu(t, out[0], out[1])


def _sym(q):
    z = jnp.zeros_like(q[..., 0])
    a, b, c = q[..., 0], q[..., 1], q[..., 2]
    return jnp.stack(
        [jnp.stack([z, c, b], -1), jnp.stack([c, z, a], -1), jnp.stack([b, a, z], -1)], -2
    )


def _sym_columns(x):
    """(..., 3, 3): ``Q(q) x = _sym_columns(x) q`` for :func:`_sym`."""
    z = jnp.zeros_like(x[..., 0])
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    return jnp.stack(
        [jnp.stack([z, x2, x1], -1), jnp.stack([x2, z, x0], -1), jnp.stack([x1, x0, z], -1)], -2
    )


def correction_sensitivity(fit, problem, imu_c: pj.Imu, run: pj.NavState):
    """``d x_fit / d p`` (P, 24): how the fitted angles and velocity move with errors ``p`` of
    the applied sensor corrections (:func:`perturbed_imu`), to first order at the solution.

    The fit minimises ``|r(x, p)|^2 + |(x - x0) / sigma_prior|^2``; at its minimum the
    implicit-function theorem with the Gauss-Newton Hessian gives ``dx/dp = -C J_x^T J_p``,
    ``C = (J_x^T J_x + prior)^-1`` the fit's own covariance and ``J_x``, ``J_p`` the whitened
    velocity residuals' Jacobians. These come from the INS error equations along the fitted
    run ``run`` (not a differentiated strapdown: ``jacfwd`` with P + 18 tangents took five
    times the fit itself), over a window of seconds (no Earth rate, transport rate or gravity
    change): the navigation-frame attitude error ``e`` and velocity error ``dv`` obey::

        e_k  = e_0 + sum_j C_j ddtheta_j,      dv_k = dv_0 + sum_j (C_j ddv_j - [C_j dv_j x] e_j)

    and the antenna velocity adds ``-[C (w x l) x] e - C [l x] dw``; ``e_0`` is the rotation of
    the fitted roll, pitch, yaw."""
    cov = fit.uncertainty.cov
    n_x = cov.shape[0]
    t = imu_c.t
    n = t.shape[0]
    dt = jnp.diff(t)
    C = pj.dcm_from_quat(run.q_nb)  # (N, 3, 3)
    eye = jnp.broadcast_to(jnp.eye(3), (n - 1, 3, 3))
    d_theta, d_v = imu_c.dtheta_b[1:], imu_c.dv_b[1:]  # row k: (t[k-1], t[k]]

    def increments(x):  # (N-1, 3, 24) d(increment)/dp of x = dtheta (k = 0) or dv (k = 3)
        k = 0 if x is d_theta else 3
        out = jnp.zeros((n - 1, 3, N_CORRECTIONS))
        out = out.at[:, :, k : k + 3].set(-dt[:, None, None] * eye)
        out = out.at[:, :, 6 + k : 9 + k].set(-eye * x[:, None, :])
        out = out.at[:, :, 12 + k : 15 + k].set(pj.skew(x))  # -mu x x = [x x] mu
        return out.at[:, :, 18 + k : 21 + k].set(-_sym_columns(x))

    C0 = C[:-1]  # attitude at each interval's start
    # e_0 as the rotation of roll, pitch, yaw: [e0 x] = dC C^T
    dC = jax.jacfwd(lambda a: pj.dcm_from_quat(pj.quat_from_rpy(a)))(fit.rpy)  # (3, 3, 3)
    W = jnp.einsum("ijk,lj->ilk", dC, C[0])  # (3, 3, 3): [e0_k x] for each angle k
    E0 = jnp.stack([W[2, 1], W[0, 2], W[1, 0]])  # (3, 3): e0 = E0 d(rpy)
    n_z = n_x + N_CORRECTIONS
    # attitude error Jacobian at every sample, (N, 3, n_z)
    de = C0 @ increments(d_theta)
    e_p = jnp.concatenate([jnp.zeros((1, 3, N_CORRECTIONS)), jnp.cumsum(de, 0)])
    e = jnp.concatenate([jnp.broadcast_to(E0, (n, 3, 3)), jnp.zeros((n, 3, n_x - 3)), e_p], axis=2)
    f_n = jnp.einsum("nij,nj->ni", C0, d_v)
    dv_p = C0 @ increments(d_v)
    ddv = jnp.concatenate([jnp.zeros((n - 1, 3, n_x)), dv_p], axis=2) - pj.skew(f_n) @ e[:-1]
    dv = jnp.concatenate([jnp.zeros((1, 3, n_z)), jnp.cumsum(ddv, 0)])
    if n_x == 6:
        dv = dv.at[:, :, 3:6].add(jnp.eye(3))
    # the antenna's lever-arm velocity C (w x l) and its change
    lever = problem.lever_arm_b
    w_b = jnp.concatenate([d_theta[:1], d_theta]) / jnp.concatenate([dt[:1], dt])[:, None]
    a_n = jnp.einsum("nij,nj->ni", C, jnp.cross(w_b, lever))
    dw = jnp.concatenate([jnp.zeros((1, 3, N_CORRECTIONS)), increments(d_theta)])
    dw = dw / jnp.concatenate([dt[:1], dt])[:, None, None]
    dw = C @ (-pj.skew(lever) @ dw)
    dv_ant = dv - pj.skew(a_n) @ e
    dv_ant = dv_ant.at[:, :, n_x:].add(dw)
    # at the fixes (linear interpolation between samples, as predict_antenna)
    fx = problem.fixes
    ok = fx.weight > 0
    t_f = jnp.where(ok, fx.t, t[0])
    k = jnp.clip(jnp.searchsorted(t, t_f) - 1, 0, n - 2)
    u = ((t_f - t[k]) / (t[k + 1] - t[k]))[:, None, None]
    at_fix = (1.0 - u) * dv_ant[k] + u * dv_ant[k + 1]  # (M, 3, n_z)
    J = -(jnp.where(ok, fx.weight, 0.0)[:, None] / fx.sigma_v)[:, :, None] * at_fix
    J = J.reshape(-1, n_z)
    return -cov @ (J[:, :n_x].T @ J[:, n_x:])


def correction_covariance(fit, problem, imu_c, run, sigma_c):
    """The sensitivity (P, 24) of :func:`correction_sensitivity` and the covariance (P, P) that
    errors of sigma ``sigma_c`` (24,), independent, give the fitted parameters."""
    S = correction_sensitivity(fit, problem, imu_c, run)
    return S, (S * sigma_c[None, :] ** 2) @ S.T


_COMPILED: dict = {}


def _compiled_for(config: cal.EulerFitConfig) -> _Compiled:
    if config not in _COMPILED:
        _COMPILED[config] = _Compiled(config)
    return _COMPILED[config]


def window_config(n_samples: int) -> cal.EulerFitConfig:
    """The fit settings of a window of ``n_samples`` IMU samples: the parallel strapdown in one
    block (a multiple of 256 covering the window; two Picard iterations)."""
    block = int(math.ceil(n_samples / 256.0) * 256)
    return cal.EulerFitConfig(method="parallel", block_size=block, picard_iterations=2)


def _state_at(traj: pj.NavState, k: int) -> pj.NavState:
    return jax.tree.map(lambda x: x[k], traj)


SENSOR_ERRORS = ("best", "stationary")  # --sensor-errors: where the IMU's corrections come from


def corrected_by_track(imu: pj.Imu, errors: pj.SensorErrors, track: dict) -> pj.Imu:
    """``imu``'s increments corrected, sample by sample, as the best method's filter corrects
    them (``_estimation.multirate``): with ``M`` the stationary span's scale/misalignment matrix
    of ``errors``, ``b`` the smoothed absolute bias, ``s`` the smoothed scale factors and ``mu``
    the smoothed triad rotations (``track``: :attr:`Solution.sensor_track`)::

        x0 = M^-1 (x - b dt),   x_corrected = x0 - s * x0 - mu x x0

    ``dt`` is each row's interval (row 0: the first interval, as :func:`pdpas_jax.correct_imu`).
    On the host (NumPy): one pass over the record, no program to compile."""
    t = np.asarray(imu.t, np.float64)
    dt = np.diff(t)
    dt = np.concatenate([dt[:1], dt])[:, None]
    sensor = track.get("sensor")
    out = []
    for x, b, scale, mis, k in (
        (imu.dtheta_b, track["gyro_bias"], errors.gyro_scale, errors.gyro_misalign, 0),
        (imu.dv_b, track["accel_bias"], errors.accel_scale, errors.accel_misalign, 3),
    ):
        off = np.asarray(mis, np.float64) * (1.0 - np.eye(3))
        M = np.eye(3) + np.diag(np.asarray(scale, np.float64)) + off
        x0 = (np.asarray(x, np.float64) - np.asarray(b, np.float64) * dt) @ np.linalg.inv(M).T
        if sensor is not None:
            s_k, mu_k = sensor[:, k : k + 3], sensor[:, 6 + k : 9 + k]
            x0 = x0 - s_k * x0 - np.cross(mu_k, x0)
        out.append(jax.device_put(x0))
    return pj.Imu(imu.t, out[0], out[1])


def best_with_sigmas(drop: pj.Drop, prep, log: StepLog):
    """The best method's solution with its sensor track (:func:`._best.run_best`) and the
    smoothed 1-sigma of the sensor-error states at every sample, (N, 24): gyro, accel bias;
    gyro, accel scale factors; gyro, accel triad rotations (the order of
    :func:`perturbed_imu`'s ``p``); then the symmetric misalignments, which no method
    estimates: the datasheet class's prior."""
    from ._best import run_best

    sol = run_best(
        drop, prep.imu, prep.ic, prep.errors, prep.bias_sigma, prep.events, log, sensor_track=True
    )
    sig = np.asarray(sol.sensor_track["sigma"])
    if sig.shape[1] < N_ESTIMATED:  # a 15-state filter: no scale / rotation states
        sig = np.pad(sig, ((0, 0), (0, N_ESTIMATED - sig.shape[1])))
    pr = sensor_prior(drop)
    sym = np.repeat([pr.gyro_misalign_rad, pr.accel_misalign_rad], 3)
    sig = np.concatenate([sig[:, :N_ESTIMATED], np.broadcast_to(sym, (sig.shape[0], 6))], 1)
    return sol, sig


def stationary_sigmas(drop: pj.Drop, bias_sigma) -> np.ndarray:
    """(24,) 1-sigma of the corrections ``--sensor-errors stationary`` applies: the stationary
    span's bias sigmas, and the datasheet class's priors of the scale factors, triad rotations
    and symmetric misalignments (not corrected at all)."""
    pr = sensor_prior(drop)
    per = [pr.gyro_scale, pr.accel_scale] + [pr.gyro_misalign_rad, pr.accel_misalign_rad] * 2
    return np.concatenate(
        [np.asarray(bias_sigma[0], np.float64), np.asarray(bias_sigma[1], np.float64)]
        + [np.full(3, float(x)) for x in per]
    )


def chained_prior(var_fit_rad2, sigma_c, every_s: float, turn_rad: float) -> np.ndarray:
    """The next window's prior sigma (deg, roll, pitch, yaw) from this fit's own variances
    ``var_fit_rad2`` (rad^2) and the corrections' sigmas ``sigma_c`` (`N_CORRECTIONS`): grown
    by the gyro bias sigma over ``every_s`` and by the gyro scale-factor, triad-rotation and
    symmetric-misalignment sigmas over the angle ``turn_rad`` the body turned in the window
    (each the largest of its three axes), at most the wide prior `PRIOR_RPY_DEG`."""
    sig = np.asarray(sigma_c, np.float64)
    gyro = {g: sig[sl][:3].max() for g, sl in CORRECTION_GROUPS.items()}  # each group: gyro, accel
    bias = gyro["bias"] * every_s
    per_rad = gyro["scale"] + gyro["misalignment"] + gyro["symmetric_misalignment"]
    var = np.asarray(var_fit_rad2, np.float64) + bias**2 + (per_rad * turn_rad) ** 2
    return np.minimum(np.rad2deg(np.sqrt(var)), np.asarray(PRIOR_RPY_DEG, np.float64))


def chain_disagrees(rpy_fit_deg, rpy_guess_deg, prior_deg, sigma_data_deg) -> bool:
    """Whether a window's data disagree with its chained prior: the chi-square of the three
    angles' moves from the warm start over `CHAIN_BREAK_CHI2`. Per angle, with prior sigma
    ``p`` and the data's own sigma ``s`` (``sigma_data``), a fit that combines them moves by
    ``(x_data - x_0) p^2 / (p^2 + s^2)``, whose spread, where the prior is right, is
    ``p^2 / sqrt(p^2 + s^2)``. An angle the window does not show (``s`` over 1000 ``p``)
    does not count."""
    d = (np.asarray(rpy_fit_deg) - np.asarray(rpy_guess_deg) + 180.0) % 360.0 - 180.0
    p, s = np.asarray(prior_deg, np.float64), np.asarray(sigma_data_deg, np.float64)
    seen = s < 1e3 * p
    spread = p**2 / np.sqrt(p**2 + np.where(seen, s, 0.0) ** 2)
    return float(np.sum(np.where(seen, d / spread, 0.0) ** 2)) > CHAIN_BREAK_CHI2


def refit_drop(
    drop: pj.Drop,
    t0: float,
    t1: float,
    every_s: float = DEFAULT_EVERY_S,
    *,
    log: StepLog | None = None,
    sensor_errors: str = "best",
    chain: bool = True,
) -> RefitResult:
    """Euler-IC fits over the windows ``[t, t + every_s]``, ``t = t0, t0 + every_s, ...< t1``.

    Args:
        drop: a loaded drop.
        t0, t1: the span of window starts, s on the drop's clock (``trajectory.csv``'s ``t``).
        every_s: window length and spacing, s.
        log: step log (default: silent).
        sensor_errors: the IMU's corrections: ``"best"`` (default), the best method's smoothed
            biases, scale factors and misalignments at every sample (the method is run once
            first; a flight's biases are not the stationary span's, and a window's tilt takes
            up an accelerometer bias error of ``b / g`` rad); ``"stationary"``, the stationary
            span's biases alone, as the paper's loop (no best-method run: the quicker start).
        chain: each window's prior from the fits before it (module docstring); False: every
            window from the wide prior alone.

    Returns:
        :class:`RefitResult`.

    Raises:
        DropError: a span outside the data, no window in it, or ``every_s <= 0``.
    """
    log = log or StepLog(None)
    if not (math.isfinite(every_s) and every_s > 0):
        raise DropError(f"--every must be > 0 s, got {every_s}")
    if sensor_errors not in SENSOR_ERRORS:
        raise DropError(f"--sensor-errors must be one of {SENSOR_ERRORS}, got {sensor_errors!r}")
    epoch = drop.epoch
    r0, r1 = t0 - epoch, t1 - epoch  # relative
    t_raw = drop.imu["t"].to_numpy(np.float64)
    lo = max(float(t_raw[0]), drop.settings.first_motion - PRE_ROLL_S)
    hi = float(t_raw[-1])
    if r0 < lo or r0 >= hi:
        raise DropError(
            f"--window start {t0:.3f} s is outside the processed IMU data "
            f"[{lo + epoch:.3f}, {hi + epoch:.3f}] s (the drop's clock; from first motion)"
        )
    # A flight's logger dropouts, bridged as `pdpas process` bridges them (up to 10 s; a window
    # across one fits the bridge's guessed increments); a drop without gaps is unchanged.
    drop, gaps = bridge_gaps(drop)
    prep = prepare_drop(drop, log)._replace(gaps=tuple(gaps))
    imu, errors = prep.imu, prep.errors
    if sensor_errors == "best" and any(not g.small for g in prep.gaps):
        # bridged IMU gaps (a flight's logger dropouts): run_best does not bridge them
        warnings.warn(
            f"{drop.settings.name}: the record has bridged IMU gaps; the refit uses the "
            "stationary span's biases (--sensor-errors stationary)",
            stacklevel=2,
        )
        sensor_errors = "stationary"
    if sensor_errors == "best":
        sol, sigma_track = best_with_sigmas(drop, prep, log)
        imu = corrected_by_track(prep.imu, prep.errors, sol.sensor_track)
        errors = pj.SensorErrors(*(np.zeros_like(np.asarray(x)) for x in prep.errors))
    else:
        sigma_track = stationary_sigmas(drop, prep.bias_sigma)[None, :]
    t = np.asarray(imu.t)
    lo, hi = float(t[0]), float(t[-1])
    dt = float(np.median(np.diff(t)))
    n_win = int(round(every_s / dt))
    if n_win < 10:
        raise DropError(f"--every {every_s} s is under 10 IMU samples ({dt:g} s each)")
    starts = []
    s = r0
    while s < min(r1, hi) - 1e-9:
        starts.append(s)
        s += every_s
    # Lead-in: the same grid back to GPS acquisition (not reported), for a warm first guess.
    acq = prep.events.gps_acquired
    lead = []
    if acq is not None and r0 > acq + every_s:
        k = math.floor((r0 - acq) / every_s)
        lead = [r0 - j * every_s for j in range(k, 0, -1)]
    lever = np.asarray(drop.settings.gps_lever_arm_m, np.float64)
    origin = cal.origin_of(drop)
    origin_t = tuple(float(x) for x in np.asarray(origin))
    n_slots = int(math.ceil(FIX_SLOTS_PER_S * every_s)) + 2
    config = window_config(n_win + 1)
    compiled = _compiled_for(config)
    compiles0, compile_s0 = compiled.compiles, compiled.compile_s

    # Forward INS from the initial condition to the first window (lead-in or reported).
    first = lead[0] if lead else starts[0]
    k_first = int(np.searchsorted(t, first))
    head = slice_imu(imu, lo, float(t[k_first]))
    head_p, n_head = pad_imu(head)
    dt_head = float(np.median(np.diff(np.asarray(head_p.t))))
    block = auto_block_size(dt_head, MECHANIZE_BLOCK_SECONDS)  # pj.mechanize's choice
    run = log.run("forward INS from the initial condition", mechanize, prep.ic.state, head_p,
                  errors, block)  # fmt: skip
    state = _state_at(run, n_head - 1)
    chain_t = [np.asarray(run.t)[:n_head]]
    chain_rpy = [np.asarray(pj.rpy_from_quat(run.q_nb))[:n_head]]
    fixes_start = prep.events.exit + 0.5 if prep.events.exit is not None else lo
    fits, problems = [], []
    wide = np.asarray(PRIOR_RPY_DEG, np.float64)
    prior_rpy = wide  # deg, about the warm start: the chained prior
    for i, w0 in enumerate([*lead, *starts]):
        report = i >= len(lead)
        k = int(np.searchsorted(t, w0 - 1e-9))
        window = jax.tree.map(lambda x, k=k: x[k : k + n_win + 1], imu)
        n_real = int(window.t.shape[0])
        window, _ = pad_imu(window, length=n_win + 1)
        tw = np.asarray(window.t)
        t_end = float(tw[n_real - 1])
        fixes = cal.fixes_from_drop(drop, max(float(tw[0]), fixes_start), t_end, size=n_slots)
        w = np.asarray(fixes.weight) > 0
        n_fix = int(w.sum())
        state = state._replace(t=jnp.asarray(tw[0]))
        entry = {
            "t0": float(tw[0]) + epoch,
            "t1": t_end + epoch,
            "fixes": n_fix,
            "fitted": n_fix >= MIN_FIXES,
        }
        if n_fix >= MIN_FIXES:
            # the window's first fix, in the tangent plane (the one GPS layer's geodetic fix)
            r_fix = np.asarray(pj.tangent_fixes(fixes, jnp.asarray(origin_t)).r_t)[w][0]
            C_nb = np.asarray(pj.dcm_from_quat(state.q_nb))
            lat, lon, h = pj.ned_to_geodetic(jnp.asarray(r_fix - C_nb @ lever), origin_t)
            v_fix = jnp.asarray(np.asarray(fixes.v_n)[w][0])
            guess = state._replace(lat_rad=lat, lon_rad=lon, h_m=h, v_n=v_fix)
            problem = cal.euler_problem(
                guess,
                window,
                fixes,
                errors=errors,
                lever_arm_b=lever,
                prior_sigma_rpy_deg=tuple(prior_rpy),
                prior_sigma_v_m_s=PRIOR_V_M_S,
            )
            sigma_c = jnp.asarray(sigma_track[min(k, len(sigma_track) - 1)])
            exe = compiled.compile(problem, sigma_c)  # outside the fit's timing
            rpy_guess = np.rad2deg(np.asarray(pj.rpy_from_quat(guess.q_nb)))
            t_fit, c_fit = time.perf_counter(), time.process_time()
            fit, seg, (sens, cov_c) = exe(problem, sigma_c)
            jax.block_until_ready((fit, seg, cov_c))
            sigma_data = np.rad2deg(np.asarray(fit.uncertainty.sigma_data[:3]))
            broken = bool(np.any(prior_rpy < wide)) and chain_disagrees(
                np.rad2deg(np.asarray(fit.rpy)), rpy_guess, prior_rpy, sigma_data
            )
            if broken:  # the window disagrees with the chain: fitted again from the wide prior
                prior_rpy = wide
                wide_rad = jnp.asarray(np.deg2rad(wide))
                problem = problem._replace(prior_sigma=problem.prior_sigma.at[:3].set(wide_rad))
                fit, seg, (sens, cov_c) = exe(problem, sigma_c)
                jax.block_until_ready((fit, seg, cov_c))
            ms = (time.perf_counter() - t_fit) * 1e3
            cpu_ms = (time.process_time() - c_fit) * 1e3  # all threads: a shared machine's
            var_fit = np.square(np.asarray(fit.uncertainty.sigma[:3]))
            var_c = np.diagonal(np.asarray(cov_c))[:3]
            sens = np.asarray(sens)[:3]
            sig_c = np.asarray(sigma_c)
            entry.update(
                rpy_deg=np.rad2deg(np.asarray(fit.rpy)).tolist(),
                sigma_rpy_deg=np.rad2deg(np.sqrt(var_fit + var_c)).tolist(),
                sigma_rpy_fit_deg=np.rad2deg(np.sqrt(var_fit)).tolist(),
                sigma_rpy_corrections_deg={
                    name: np.rad2deg(np.sqrt(np.sum((sens[:, sl] * sig_c[sl]) ** 2, 1))).tolist()
                    for name, sl in CORRECTION_GROUPS.items()
                },
                v_n=np.asarray(fit.v_n).tolist(),
                yaw_observable=_yaw_known(fit, var_fit + var_c, config, chain),
                residual_rms_m_s=float(fit.rms),
                reduced_chi2=float(fit.uncertainty.reduced_chi2),
                iterations=int(fit.iterations),
                ms=ms,
                cpu_ms=cpu_ms,
                prior_rpy_deg=prior_rpy.tolist(),
                chain_broken=broken,
            )
            if chain:
                turn = float(np.sum(np.linalg.norm(np.asarray(window.dtheta_b), axis=1)))
                prior_rpy = chained_prior(var_fit, sigma_c, every_s, turn)
        else:
            seg = mechanize(state, window, errors, block_size=config.block_size)
            rpy0 = np.rad2deg(np.asarray(pj.rpy_from_quat(state.q_nb)))
            entry.update(
                rpy_deg=rpy0.tolist(), sigma_rpy_deg=[math.nan] * 3, ms=0.0, cpu_ms=0.0
            )  # coasting: the INS's angles, no fit
            prior_rpy = wide  # the chain starts again
        if report:
            fits.append(entry)
            if entry["fitted"]:
                problems.append((problem, sigma_c))
        state = _state_at(seg, n_real - 1)
        chain_t.append(np.asarray(seg.t)[1:n_real])
        chain_rpy.append(np.asarray(pj.rpy_from_quat(seg.q_nb))[1:n_real])
    return RefitResult(
        fits=fits,
        lead_in=len(lead),
        compiles=compiled.compiles - compiles0,
        compile_s=compiled.compile_s - compile_s0,
        window_samples=n_win + 1,
        fix_slots=n_slots,
        chain_t=np.concatenate(chain_t),
        chain_rpy_deg=np.unwrap(np.concatenate(chain_rpy), period=360.0, axis=0),
        info={
            "gps_acquired": None if acq is None else acq + epoch,
            "epoch": epoch,
            "sensor_errors": sensor_errors,
            "chain": chain,
        },
        problems=problems,
    )


def _yaw_known(fit, var_rpy, config: cal.EulerFitConfig, chain: bool) -> bool:
    """The fit's yaw-observable flag. Chained (the chained prior is already narrow, so the
    fit's own test, against its prior, does not apply): the yaw is known, from this window or
    the ones before it, its whole sigma (the fit's and the corrections', ``var_rpy`` rad^2)
    under ``yaw_sigma_max_deg`` and under ``observable_fraction`` of `PRIOR_RPY_DEG`."""
    if not chain:
        return bool(fit.yaw_observable)
    sigma = float(np.rad2deg(np.sqrt(var_rpy[2])))
    return sigma <= min(config.yaw_sigma_max_deg, config.observable_fraction * PRIOR_RPY_DEG[2])


def print_fits(result: RefitResult) -> None:
    """The table of fits: window start, angles with 1-sigma, fixes, time."""
    print(
        f"{'t0 s':>12s} {'roll deg':>17s} {'pitch deg':>17s} {'yaw deg':>18s} "
        f"{'fixes':>5s} {'ms':>8s}"
    )
    for f in result.fits:
        if not f["fitted"]:
            print(f"{f['t0']:12.3f}   (no fit: {f['fixes']} GPS fixes in the window; INS coasts)")
            continue
        (r, p, y), (sr, sp, sy) = f["rpy_deg"], f["sigma_rpy_deg"]
        print(
            f"{f['t0']:12.3f} {r:8.3f} +-{sr:6.3f} {p:8.3f} +-{sp:6.3f} {y:9.3f} +-{sy:6.3f} "
            f"{f['fixes']:5d} {f['ms']:8.1f}"
        )


def plot_refit(result: RefitResult, drop: pj.Drop, path: Path) -> Path:
    """The fitted angles (points with 1-sigma bars) against the reference and the chain's INS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epoch = drop.epoch
    fitted = [f for f in result.fits if f["fitted"]]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    ref = drop.truth if drop.truth is not None else drop.ktm
    ref_name = "truth" if drop.truth is not None else "KTM"
    lo = min(f["t0"] for f in result.fits) - 2.0 - epoch
    hi = max(f["t1"] for f in result.fits) + 2.0 - epoch
    sel = (result.chain_t >= lo) & (result.chain_t <= hi)
    for j, (ax, name) in enumerate(zip(axes, ("roll", "pitch", "yaw"), strict=True)):
        ax.plot(result.chain_t[sel] + epoch, result.chain_rpy_deg[sel, j], lw=0.8,
                color="0.5", label="refit chain INS")  # fmt: skip
        col = f"{name}_deg"
        if ref is not None and col in ref:
            rt = ref["t"].to_numpy()
            rs = (rt >= lo) & (rt <= hi)
            ref_deg = np.rad2deg(np.unwrap(np.deg2rad(ref[col].to_numpy())))[rs]
            ax.plot(rt[rs] + epoch, ref_deg, lw=1.0, color="k", label=ref_name)
        if fitted:
            x = [f["t0"] for f in fitted]
            y = np.array([f["rpy_deg"][j] for f in fitted])
            if ref is not None and col in ref:  # put the fitted angle on the reference's branch
                r_at = np.interp(np.array(x) - epoch, rt, np.unwrap(np.deg2rad(ref[col])) / DEG)
                y = r_at + (y - r_at + 180.0) % 360.0 - 180.0
            e = [f["sigma_rpy_deg"][j] for f in fitted]
            ax.errorbar(x, y, yerr=e, fmt="o", ms=3, color="C3", capsize=2, label="Euler-IC fit")
        ax.set_ylabel(f"{name}, deg")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("t, s (drop clock)")
    n = result.window_samples - 1
    fig.suptitle(f"{drop.settings.name}: Euler-IC re-fits, windows of {n} IMU intervals")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def refit_command(args: argparse.Namespace) -> int:
    """``pdpas refit DROP --window T0:T1 [--every S] [--json FILE] [--plot FILE]``."""
    t_start = time.perf_counter()
    t0, t1 = parse_window(args.window)
    # As `pdpas process`: a flight's gaps are left in the record and bridged by refit_drop; a
    # drop keeps its rule (gaps are an error, or filled up to 1 s with --repair).
    drop = pj.load_drop(args.drop, repair=args.repair, allow_gaps=True)
    if drop.settings.kind == "drop" and len(bridge_gaps_spans(drop)):
        drop = pj.load_drop(args.drop, repair=args.repair)
    log = StepLog(print)
    print(f"pdpas refit {args.drop}: windows of {args.every:g} s from {t0:g} to {t1:g} s")
    options = (t0, t1, args.every, args.sensor_errors, bool(args.repair), bool(args.no_chain))
    with _executables.remembered(_executables.drop_tag("refit", args.drop, options)):
        result = refit_drop(
            drop, t0, t1, args.every, log=log, sensor_errors=args.sensor_errors,
            chain=not args.no_chain,
        )  # fmt: skip
    print_fits(result)
    done = [f["ms"] for f in result.fits if f["fitted"]]
    warm = done[1:] if result.lead_in == 0 else done
    print(
        f"{len(done)} fits ({result.lead_in} lead-in), {result.compiles} fit program(s) "
        f"compiled or loaded ({result.compile_s:.1f} s); warm fit median "
        f"{(float(np.median(warm)) if warm else math.nan):.1f} ms"
    )
    if args.json:
        doc = {
            "drop": drop.settings.name,
            "window": [t0, t1],
            "every_s": args.every,
            "lead_in_fits": result.lead_in,
            "sensor_errors": result.info["sensor_errors"],
            "chain": result.info["chain"],
            "compilations": result.compiles,
            "compile_s": result.compile_s,
            "fits": result.fits,
        }
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2, allow_nan=True))
        print(f"wrote {path}")
    if args.plot:
        print(f"wrote {plot_refit(result, drop, Path(args.plot))}")
    print(f"done in {time.perf_counter() - t_start:.1f} s")
    return 0
