"""The aircraft antenna's position at first motion from the whole run-in: the 1553 bus and the
payload receiver's re-broadcast fixes blended (issue 13, "a start from the whole aircraft
phase").

Before exit the payload's receiver tracks the aircraft's re-broadcast signal, so every fix of the
run-in is a fix of the aircraft's GPS antenna, the same point the 1553 bus reports. Their
difference at the fix times::

    d_i = gps_i - bus(t_i) = e_gps,i - e_bus(t_i)

removes the aircraft's motion entirely. The bus error of an aircraft navigator (a GPS/INS blend)
wanders over minutes; the receiver's error is white noise plus a slowly varying part. Both
slowly varying errors are taken as first-order Gauss-Markov processes, the bus's of the stated
sigma over ``bus_correlation_s`` (5 min), the receiver's of its correlated level over
``receiver_correlation_s`` (1 min; a modern receiver, issue 13), and the bus error at ``t``
follows from all the ``d`` by Gaussian conditioning (Rasmussen & Williams 2006, eq. 2.19)::

    e_bus(t) | d  ~  N(k^T K^-1 d,  s_bus^2 - k^T K^-1 k),   K = Cov(d),  k = Cov(d, e_bus(t))

so the antenna at ``t`` is ``bus(t) - k^T K^-1 d``: the bus and the receiver blended by their
error models, the recent fixes weighed most where the bus error wanders. (A straight line
fitted to ``d`` and read at ``t``, the first form of this blend, missed the bus's wander within
the window, ~0.5 m over a minute, and stated a sigma without it: on nine of the accuracy
study's drops its horizontal antenna errors were 1.4-1.6 times its sigma RMS, the
conditioning's 1.0.) Neither correlation time is stated by a drop. They are estimated from the
differences where the differences tell them, and the worst case is kept where they do not: per
axis, the Gaussian likelihood of ``d`` under each pair of a sweep (a third to three times the
nominal bus time, half to twice the receiver's: 9 pairs) gives the pairs the data do not reject
(the 95 % likelihood-ratio region, chi-square of 2 degrees of freedom), and the sigma reported
is the largest error variance of the weights over those pairs only (the weights the nominal
pair's while it is kept, else the most likely pair's).

The physics of the rule: ``d`` holds the *sum* of the receiver's and the bus's slowly varying
errors, and the blend needs their *split* (the bus's share at ``t``). The sum's spectrum tells
the split only through the two times' different shapes, i.e. from a run-in several receiver
correlation times long, whose differences show the receiver's part decorrelating against the
bus's slower wander; the receiver amplitude stays the stated figure's (the level common to the
whole window is the same for either source). On a run-in shorter than the receiver's
correlation time (the short simulated drops: ~50 s of fixes against 60 s) the likelihood is
flat, all 9 pairs are kept and the worst case over the whole sweep stands; a 20-minute run-in
with a fast receiver and a slow bus keeps ~3 (``tests/test_runin_conditioning.py``). Even with a
long run-in a fast bus with a slow receiver (100 / 120 s) mimics a slow bus with a fast one
(900 / 30 s) often enough that the region stays wider than the truth: the rule is conservative
by construction, never below the error variance of its weights under a kept pair. Measured on
the accuracy study's 27 run-ins (seeds 1000-1002, 2000-2002, 3000-3002, modern receiver): 6-9
pairs kept per axis; the stated sigma 0.62 / 0.64 / 1.19 m RMS (n, e, d) against the nominal
pair's (the simulator's own times) 0.55 / 0.58 / 1.03 m: the worst case costs 10-15 %. Against
the true antenna on 30 CDS drops (seeds 1000-1029) the vertical z = error / sigma RMS is 0.84,
the horizontal 0.7 / 0.76.

What the data say and what is assumed:

* the white level per axis is *measured*: half the variance of the first differences of ``d``
  (consecutive fixes 0.1-1 s apart: the slowly varying errors of both sources cancel);
* the receiver's stated per-fix sigma (``pos_sigma_m``, one number, the RMS over the axes) is
  split over the axes in the measured white shape (horizontal and vertical errors are range
  errors mapped through the same satellite geometry), and its part above the white level is the
  correlated error; at least half the white level is kept as correlated (multipath and
  atmosphere never average out entirely);
* the bus position sigma is the aircraft IC's stated figure (``bus_position_sigma_m``).

The antenna-to-load-station offset is not observable this way (both sources see the antenna);
its prior sigma stays in the initial condition's position sigma.
"""

import functools
from typing import NamedTuple

import numpy as np
from threadpoolctl import threadpool_limits

import pdpas_jax as pj


def _one_blas_thread(fn):
    """``fn`` run with NumPy's BLAS/LAPACK limited to one thread (``threadpoolctl``). Its
    matrices are a few hundred rows: one thread does them in tens of milliseconds, while
    OpenBLAS's threads, spinning beside XLA's and other processes on a busy machine, made the
    same solves 3-5x slower in wall time and CPU (measured on a 2-core machine: this function
    on a short CDS drop's 293 fixes, 0.26 s wall / 0.21 s CPU with three spinning processes
    beside it, 0.075 / 0.045 s with one thread; a warm ``pdpas process``'s start-conditions
    step, 0.14 s on a quiet machine, took 2.7-5.5 s at load 5-7). Results are unchanged to
    rounding (~1e-14: the order of BLAS's sums)."""

    @functools.wraps(fn)
    def limited(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return limited


class RunInAntenna(NamedTuple):
    """The blended aircraft-antenna correction at one time (see :func:`runin_antenna`)."""

    correction_n: np.ndarray  # (3,) m, NED: add to the bus antenna position at t
    sigma_n: np.ndarray  # (3,) m, NED: 1-sigma of the blended antenna position
    gps_sigma_n: np.ndarray  # (3,) m: 1-sigma of the receiver-only (averaged) antenna position
    white_m: np.ndarray  # (3,) m: measured white level of the fixes per axis
    correlated_m: np.ndarray  # (3,) m: the stated sigma's part above it (not averaged)
    fixes: int  # fixes averaged
    span_s: float  # s, first to last fix used
    # (3, 2) s: the bus's and the receiver's correlation times of the weights, per axis (the
    # most likely pair of the sweep given the fixes, :func:`_blend_axis`)
    correlation_times_s: np.ndarray | None = None
    # (3,): how many of the sweep's 9 pairs the fixes do not reject (9: the data cannot tell
    # the correlation times; the sigma is the worst case over all of them)
    times_kept: np.ndarray | None = None


def _bus_position_at(drop: pj.Drop, t: np.ndarray) -> np.ndarray:
    bus = drop.bus1553
    tb = bus["t"].to_numpy(np.float64)
    return np.stack(
        [np.interp(t, tb, bus[c].to_numpy(np.float64)) for c in ("lat_deg", "lon_deg", "h_m")], -1
    )


@_one_blas_thread
def runin_antenna(
    drop: pj.Drop,
    t: float,
    *,
    window_s: float = 60.0,
    bus_position_sigma_m=(2.0, 2.0, 3.0),
    min_fixes: int = 20,
    gate_sigmas: float = 5.0,
    bus_correlation_s: float = 300.0,
    receiver_correlation_s: float = 60.0,
    max_fixes: int = 1200,
) -> RunInAntenna | None:
    """Blend the re-broadcast fixes of the ``window_s`` before ``t`` with the 1553 bus
    (module docstring: the bus error at ``t`` conditioned on every fix minus bus).

    Args:
        drop: with ``bus1553`` and ``gps`` tables (fixes before exit: the aircraft antenna).
        t: s, relative to the drop epoch, no later than first motion (the fixes used end there).
        window_s: s of run-in used before ``t``.
        bus_position_sigma_m: (3,) m, NED 1-sigma of the bus antenna position.
        min_fixes: fewer usable fixes give None (the bus alone is used).
        gate_sigmas: a receiver-minus-bus offset beyond this many sigmas of the two sources'
            stated errors (on any axis) means they disagree (a datum, a shifted receiver, a
            wrong bus word): None, the bus alone is used, rather than a start pulled to either.
        bus_correlation_s, receiver_correlation_s: s, the nominal correlation times of the
            bus's and the receiver's slowly varying errors (module docstring).
        max_fixes: a longer run-in is averaged in blocks of consecutive fixes down to this
            many (the conditioning's cost grows with its square).

    Returns:
        :class:`RunInAntenna`, or None without enough fixes inside the bus record or when the
        two sources disagree.
    """
    bus, gps = drop.bus1553, drop.gps
    if bus is None or not len(bus) or gps is None or not len(gps):
        return None
    tb = bus["t"].to_numpy(np.float64)
    tg = gps["t"].to_numpy(np.float64)
    t_end = min(float(t), float(drop.settings.first_motion))
    sel = (tg >= max(t_end - window_s, tb[0])) & (tg <= min(t_end, tb[-1]))
    if sel.sum() < min_fixes:
        return None
    tg = tg[sel]
    llh_g = gps.loc[sel, ["lat_deg", "lon_deg", "h_m"]].to_numpy(np.float64)
    llh_b = _bus_position_at(drop, tg)
    lat = np.deg2rad(llh_b[:, 0])
    R_M, R_N = (np.asarray(r) for r in pj.radii(lat))
    dlon = (llh_g[:, 1] - llh_b[:, 1] + 180.0) % 360.0 - 180.0
    d = np.stack(
        [
            np.deg2rad(llh_g[:, 0] - llh_b[:, 0]) * (R_M + llh_b[:, 2]),
            np.deg2rad(dlon) * (R_N + llh_b[:, 2]) * np.cos(lat),
            -(llh_g[:, 2] - llh_b[:, 2]),
        ],
        -1,
    )
    # Outliers (a multipath jump, a bad bus word): 5 robust sigmas from the median.
    med = np.median(d, axis=0)
    mad = 1.4826 * np.median(np.abs(d - med), axis=0)
    ok = np.all(np.abs(d - med) <= 5.0 * np.maximum(mad, 1e-3), axis=1)
    d, tg = d[ok], tg[ok]
    if d.shape[0] < min_fixes:
        return None
    dt = np.diff(tg)
    close = (dt > 0.0) & (dt <= 1.0)
    if close.sum() < min_fixes // 2:
        return None
    white2 = 0.5 * np.var(np.diff(d, axis=0)[close], axis=0)
    white2 = np.maximum(white2, 1e-6)
    if "pos_sigma_m" in gps:
        stated = float(np.median(gps.loc[sel, "pos_sigma_m"].to_numpy(np.float64)))
    else:
        stated = float(pj.DEFAULT_POS_SIGMA_M)
    stated2_axis = stated**2 * 3.0 * white2 / white2.sum()
    corr2 = np.maximum(stated2_axis - white2, 0.25 * white2)
    bus2 = np.asarray(bus_position_sigma_m, np.float64) ** 2
    # A datum or a shifted receiver: the two sources disagree beyond their stated errors.
    if np.any(np.abs(np.median(d, axis=0)) > gate_sigmas * np.sqrt(bus2 + corr2 + white2)):
        return None
    n = d.shape[0]
    # A long run-in in blocks of m consecutive fixes averaged (their white part by m; the
    # correlated parts hardly change over m fixes), the latest fix ending the last block.
    m = -(-n // max_fixes)
    if m > 1:
        n_b = n // m
        d = d[n - n_b * m :].reshape(n_b, m, 3).mean(1)
        tg = tg[n - n_b * m :].reshape(n_b, m).mean(1)
    white_eff2 = white2 / m
    lag_d = np.abs(tg[:, None] - tg[None, :])
    lag_t = np.abs(t_end - tg)
    nominal = (bus_correlation_s, receiver_correlation_s)
    # The sweep: a third to three times the nominal bus time, half to twice the receiver's.
    grid = [
        (bus_correlation_s * fb, receiver_correlation_s * fr)
        for fb in (1.0 / 3.0, 1.0, 3.0)
        for fr in (0.5, 1.0, 2.0)
    ]
    memo: dict = {}  # the decay matrices of these lags, shared by the axes and the sweep
    # The likelihood of the correlation times on the differences in blocks of at most
    # _LIKELIHOOD_FIXES (blocks of 2 s on a 5-minute run-in, 0.35 s on a short drop's 50 s:
    # far shorter than the shortest time of the sweep, which the averaging hardly changes;
    # 27 factorisations of 150 rows instead of up to 1200).
    m_l = -(-d.shape[0] // _LIKELIHOOD_FIXES)
    n_l = d.shape[0] // m_l
    d_l = d[d.shape[0] - n_l * m_l :].reshape(n_l, m_l, 3).mean(1)
    tg_l = tg[d.shape[0] - n_l * m_l :].reshape(n_l, m_l).mean(1)
    lag_l = np.abs(tg_l[:, None] - tg_l[None, :])
    memo_l: dict = {}
    corrected, var = np.empty(3), np.empty(3)
    gps_var = np.empty(3)
    kept = np.zeros(3, int)
    tau_ml = np.empty((3, 2))
    for i in range(3):
        est, var[i], accepted, best = _blend_axis(
            d[:, i],
            lag_d,
            lag_t,
            bus2[i],
            corr2[i],
            white_eff2[i],
            grid,
            nominal,
            memo,
            like=(d_l[:, i], lag_l, white_eff2[i] / m_l, memo_l),
        )
        corrected[i] = est
        kept[i] = len(accepted)
        tau_ml[i] = best
        # The receiver alone (a bus prior 100 times wider): what the fixes say on their own.
        _, gps_var[i] = _conditioning_weights(
            lag_d, lag_t, 1e4 * bus2[i], corr2[i], white_eff2[i], *best, memo=memo
        )
    return RunInAntenna(
        correction_n=corrected,
        sigma_n=np.sqrt(var),
        gps_sigma_n=np.sqrt(np.minimum(gps_var, 1e4 * bus2)),
        white_m=np.sqrt(white2),
        correlated_m=np.sqrt(corr2),
        fixes=int(n),
        span_s=float(tg[-1] - tg[0]),
        correlation_times_s=tau_ml,
        times_kept=kept,
    )


# The likelihood-ratio bound of the correlation times' confidence region: chi-square of 2
# degrees of freedom at 95 % (the pair of times; Wilks' theorem), as half the -2 ln LR.
_REGION_HALF_CHI2 = 0.5 * 5.991
_LIKELIHOOD_FIXES = 150  # the likelihood's differences averaged in blocks down to this many


def _likely_times(d, lag, bus2, corr2, white2, grid, memo=None):
    """The pairs ``(bus_s, receiver_s)`` of ``grid`` the fix-minus-bus differences ``d`` do
    not reject, and the most likely one.

    The Gaussian log-likelihood of ``d`` under each pair's covariance (Rasmussen & Williams
    2006, eq. 5.8), ``L = -d K^-1 d / 2 - log|K| / 2``; a pair is kept while
    ``2 (L_max - L) <= chi2_2(95 %)`` (the likelihood-ratio confidence region of the two
    times, Wilks' theorem).

    Returns (the kept pairs, the most likely pair).
    """
    logliks = []
    for bus_s, receiver_s in grid:
        K, _ = _covariances(lag, lag[-1], bus2, corr2, white2, bus_s, receiver_s, memo)
        cf = np.linalg.cholesky(K)
        # L z = d (at most _LIKELIHOOD_FIXES rows: NumPy's LU solve, not scipy.linalg's
        # triangular one, whose import was 0.12 s of every pdpas process)
        z = np.linalg.solve(cf, d)
        logliks.append(-0.5 * float(z @ z) - float(np.sum(np.log(np.diag(cf)))))
    l_max = max(logliks)
    kept = [g for g, ll in zip(grid, logliks, strict=True) if l_max - ll <= _REGION_HALF_CHI2]
    return kept, grid[int(np.argmax(logliks))]


def _blend_axis(d, lag_d, lag_t, bus2, corr2, white2, grid, nominal, memo=None, like=None):
    """One axis of the blend, its correlation times estimated where the fixes tell them.

    The pairs of correlation times the differences do not reject (:func:`_likely_times`, on
    ``like = (d, lag, white2, memo)``, the differences in coarser blocks, default ``d``'s own)
    are kept. The weights are the nominal pair's while it is kept (where the likelihood is flat
    its most likely pair is noise, and weights tuned to it err more over the region), else the
    most likely pair's; the variance stated is the largest error variance of those weights over
    the kept pairs. A run-in several correlation times long, whose differences show how fast
    the receiver's error decorrelates against the bus's wander, keeps a few pairs and states
    the sigma they allow; a run-in shorter than the correlation times (a flat likelihood) keeps
    all of them, and the worst case over the whole sweep stands.

    Returns (the antenna correction, its variance, the kept pairs, the pair of the weights).
    """
    d_l, lag_l, white2_l, memo_l = (d, lag_d, white2, memo) if like is None else like
    kept, best = _likely_times(d_l, lag_l, bus2, corr2, white2_l, grid, memo_l)
    pair = nominal if nominal in kept else best
    a, _ = _conditioning_weights(lag_d, lag_t, bus2, corr2, white2, *pair, memo=memo)
    var = max(
        _estimator_variance(a, lag_d, lag_t, bus2, corr2, white2, bus_s, receiver_s, memo)
        for bus_s, receiver_s in kept
    )
    return -(a @ d), var, kept, pair


def _decay(lag, s, memo, tag):
    """``exp(-lag / s)``, kept in ``memo`` (one dict per pair of lag arrays) when given: the
    sigma's sweep over correlation times uses each of a few matrices on all three axes."""
    if memo is None:
        return np.exp(-lag / s)
    key = (tag, s)
    if key not in memo:
        memo[key] = np.exp(-lag / s)
    return memo[key]


def _covariances(lag_d, lag_t, bus2, corr2, white2, bus_s, receiver_s, memo=None):
    """Covariance of the fix-minus-bus differences ``d = e_gps - e_bus`` (receiver
    Gauss-Markov plus white, bus Gauss-Markov: ``(n, n)``) and their covariance with the bus
    error at ``t``, ``Cov(d_i, e_bus(t))`` (``(n,)``)."""
    K = corr2 * _decay(lag_d, receiver_s, memo, "d") + bus2 * _decay(lag_d, bus_s, memo, "d")
    K[np.diag_indices_from(K)] += white2
    k = -bus2 * _decay(lag_t, bus_s, memo, "t")
    return K, k


def _conditioning_weights(lag_d, lag_t, bus2, corr2, white2, bus_s, receiver_s, memo=None):
    """Weights ``a`` with ``E[e_bus(t) | d] = a @ d`` (Gaussian conditioning, Rasmussen &
    Williams 2006 eq. 2.19) and the posterior variance of ``e_bus(t)``."""
    K, k = _covariances(lag_d, lag_t, bus2, corr2, white2, bus_s, receiver_s, memo)
    # One LU solve of K (2/3 n^3): a Cholesky factor's two triangular systems solved by NumPy's
    # general solve (it has no triangular one) cost 1/3 + 4/3 n^3, and n is every fix of the
    # run-in (~1,000 on a ten-minute drop: 0.3 s of its start, measured)
    a = np.linalg.solve(K, k)
    return a, float(max(bus2 - k @ a, 0.0))


def _estimator_variance(a, lag_d, lag_t, bus2, corr2, white2, bus_s, receiver_s, memo=None):
    """Error variance of the estimate ``a @ d`` of ``e_bus(t)`` when the errors follow the
    correlation times ``bus_s`` and ``receiver_s`` (not necessarily the weights' own):
    ``a K a - 2 a k + s_bus^2``, with ``a K a`` summed term by term (no ``K`` built)."""
    aKa = (
        corr2 * (a @ (_decay(lag_d, receiver_s, memo, "d") @ a))
        + bus2 * (a @ (_decay(lag_d, bus_s, memo, "d") @ a))
        + white2 * (a @ a)
    )
    k = -bus2 * _decay(lag_t, bus_s, memo, "t")
    return float(max(aKa - 2.0 * a @ k + bus2, 0.0))


class LoadStation(NamedTuple):
    """The antenna-to-load-station offset fitted over the run-in (see :func:`fit_load_station`)."""

    offset_a: np.ndarray  # (3,) m, aircraft FRD: antenna -> load station (the IMU)
    cov_a: np.ndarray  # (3, 3) m^2, its covariance (prior and data)
    prior_a: np.ndarray  # (3,) m, the stated offset it replaces
    residual_m_s: float  # RMS velocity residual of the fit
    samples: int  # bus samples used
    span_s: float


def _skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices, ``skew(w) @ x = w x x``."""
    z = np.zeros(w.shape[:-1])
    return np.stack(
        [
            np.stack([z, -w[..., 2], w[..., 1]], -1),
            np.stack([w[..., 2], z, -w[..., 0]], -1),
            np.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def _correlation_time(res: np.ndarray) -> float:
    """Integrated autocorrelation time (in samples) of the (n, 3) residuals,
    ``1 + 2 sum_k rho_k`` up to the first negative lag (axes pooled): how many samples hold one
    independent error (a smooth bus velocity, an accelerometer bias wandering over the window)."""
    r0 = res - res.mean(0)
    c0 = max(float(np.sum(r0 * r0)), 1e-30)
    tau = 1.0
    for k in range(1, r0.shape[0] // 4):
        rho = float(np.sum(r0[k:] * r0[:-k])) / c0
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return tau


def _dcm_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """NumPy ``pj.dcm_from_rpy`` (3-2-1, ``C_nb = Rz Ry Rx``) for (..., 3) angles."""
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    return np.stack(
        [
            np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], -1),
            np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], -1),
            np.stack([-sp, sr * cp, cr * cp], -1),
        ],
        -2,
    )


@_one_blas_thread
def fit_load_station(
    drop: pj.Drop,
    t: float,
    rigging_rpy,
    *,
    window_s: float = 60.0,
    guard_s: float = 1.0,
    prior_sigma_m: float = 0.5,
    tilt_sigma_rad: float = np.deg2rad(1.0),
    bias_sigma_m_s2: float = 0.03,
    gyro_bias_sigma_rad_s=0.0,
    gyro_scale_sigma: float = 0.0,
    accel_scale_sigma: float = 0.0,
    gate_sigmas: float = 5.0,
    min_samples: int = 200,
    gyro_bias_b=None,
    imu: pj.Imu | None = None,
    drift_knot_s: float = 5.0,
    block_s: float = 1.0,
    rigging_sigma_rad=None,
) -> LoadStation | None:
    """The antenna-to-load-station offset from the run-in: the payload's IMU against the 1553
    bus velocity while the load sits at its station (issue 13, "through the antenna-to-load-
    station offset (fitted, now observable)").

    The load station moves with the aircraft, ``v_load = v_antenna + C_na (w_a x r)`` (``r``
    the offset in the aircraft frame, ``w_a`` the aircraft's rate: the payload gyros' rate
    rotated through the rigging). The payload's own velocity change over the window is its
    specific force integrated, ``V(t) = sum C_nb dv + g dt``; so, at the bus samples,::

        V(t_j) - v_bus(t_j) = C_na,j [w_a,j x] r - u(t_j) + A_j dpsi

    with the nuisances ``u(t)``, a velocity error that wanders slowly (``v_load(t0)``, the
    gravity model, Coriolis, and the accelerometer bias's in-run wander integrated: a
    piecewise-linear spline in time with knots every ``drift_knot_s``), and the payload's tilt
    error ``dpsi`` (``A_j = sum C_nb [dv x]``), solved by least squares with the stated offset
    as prior (``prior_sigma_m`` per axis). The rows are averaged over blocks of ``block_s``
    first: the rate ``w_a`` read from the gyro over one bus interval carries the gyro's white
    noise (``ARW / sqrt(interval)``), and noise in a regressor biases least squares towards
    zero (errors in variables), here the offset towards the antenna; over a block the rate's
    noise is ``sqrt(block / interval)`` times smaller and its bias, which goes with the
    noise's variance, that many squared. Measured on simulated drops (seeds 1003-1006, three
    scenarios; offset error RMS along-track / lateral / vertical against truth, the stated
    offset's own error 0.75 / 0.41 / 0.24 m): the constant acceleration error and the rate
    of one bus interval left the paper-grade fit at 0.75 / 0.39 / 0.20 m and the consumer
    fit at 0.54 / 0.37 / 0.10 m (their along-track errors all of one sign, +0.1 to +2.5 m
    with the drift spline alone: the errors-in-variables bias of a noisy gyro), with the
    spline and 1 s blocks 0.20 / 0.38 / 0.14 and 0.16 / 0.24 / 0.09 m, their z = error /
    sigma RMS 0.85-1.1; tactical 0.10 / 0.25 / 0.04 -> 0.09 / 0.18 / 0.06 m.

    The aircraft's pitch and yaw rates (the ramp-out attitude change, turbulence) make
    the along-track component observable; with a steady aircraft the data say nothing and the
    prior is returned unchanged, with its sigma. The velocity noise is the fit's residual,
    inflated by its integrated autocorrelation time (a bus velocity from an INS blend is smooth,
    a poor accelerometer's bias wanders within the window: fewer independent samples than bus
    words), which also shrinks the fit to the prior where the model does not hold.

    Args:
        drop: with ``bus1553`` and the IMU record covering the run-in.
        t: s, first motion (relative to the drop epoch); the window ends ``guard_s`` before it.
        rigging_rpy: (3,) rad, the rigging offset (payload in the aircraft frame).
        window_s, guard_s: s of run-in used, and left out before ``t`` (first motion's time is
            uncertain: the load must still sit at its station).
        prior_sigma_m: m, 1-sigma per axis of the stated offset.
        tilt_sigma_rad: rad, 1-sigma of the payload's tilt error (prior of ``dpsi``).
        bias_sigma_m_s2: m/s^2, 1-sigma of the accelerometer bias (body frame).
        gyro_bias_sigma_rad_s, gyro_scale_sigma, accel_scale_sigma: 1-sigmas of the sensor's
            gyro bias and the scale-factor errors (the datasheet class): estimated with the
            offset (columns of the fit, to first order about the stated offset), so that a
            poor sensor's errors widen the offset's covariance instead of biasing it; zero:
            left out.
        gyro_bias_b: (3,) rad/s, body: the gyro bias known from the stationary span, taken
            off the rates first (a consumer gyro's turn-on bias, ~1 deg/s, is larger than the
            aircraft's rates that make the offset observable); ``gyro_bias_sigma_rad_s`` is
            then the sigma of what is left.
        imu: the increments to use (those the bias was estimated on, e.g. a unit's
            calibration applied); default the drop's own.
        gate_sigmas: a fitted offset further than this from the prior (in the prior's and the
            fit's sigmas) means the model does not hold (a load not rigid in the aircraft, a
            bad bus word): None.
        min_samples: fewer bus samples in the window give None.
        drift_knot_s: s, knot spacing of the velocity nuisance's spline (slower than the
            aircraft's swing that makes the offset observable, faster than a poor
            accelerometer's bias wander).
        block_s: s, the rows averaged over blocks of this length (at least one bus interval).
        rigging_sigma_rad: (3,) rad, 1-sigma of the rigging offset (the initial condition's):
            its error rotates the payload's rate into the aircraft frame wrongly and the fitted
            offset with it, estimated with the offset (columns, as the sensor's errors); None:
            left out. Measured on full-length simulated drops (consumer personnel seed 9, CDS
            seed 5): lateral 0.53 / 0.39 m off at a sigma of 0.12 / 0.11 m without it, 0.02 /
            0.12 m at 0.17 / 0.22 m with it; the short drops of seeds 1003-1006 unchanged.

    Returns:
        :class:`LoadStation`, or None (no bus, no stated offset, too little data, gated).
    """
    bus = drop.bus1553
    prior = drop.settings.antenna_to_load_station_m
    if bus is None or not len(bus) or prior is None:
        return None
    prior = np.asarray(prior, np.float64)
    t1 = float(t) - guard_s
    t0 = t1 - window_s
    tb = bus["t"].to_numpy(np.float64)
    if imu is None:
        imu = pj.imu_from_drop(drop, t0 - 0.5, t1 + 0.5)
    else:
        t_all = np.asarray(imu.t, np.float64)
        k0, k1 = np.searchsorted(t_all, [t0 - 0.5, t1 + 0.5])
        imu = type(imu)(*(np.asarray(x)[k0:k1] for x in imu))
    ti = np.asarray(imu.t, np.float64)
    dv = np.asarray(imu.dv_b, np.float64)
    dth = np.asarray(imu.dtheta_b, np.float64)
    if gyro_bias_b is not None:  # the swing is read from the rates: a poor gyro's bias first
        dth = (
            dth
            - np.asarray(gyro_bias_b, np.float64)
            * np.diff(np.asarray(imu.t, np.float64), prepend=float(imu.t[0]))[:, None]
        )
    if ti.size < 10:
        return None
    t0 = max(t0, tb[0], ti[1])
    t1 = min(t1, tb[-1], ti[-1] - 0.1)
    sel = (tb >= t0) & (tb <= t1)
    if sel.sum() < min_samples:
        return None
    ang = np.unwrap(np.deg2rad(bus[["roll_deg", "pitch_deg", "heading_deg"]].to_numpy()), axis=0)
    vel = bus[["vn", "ve", "vd"]].to_numpy(np.float64)
    C_rig = _dcm_from_rpy(np.asarray(rigging_rpy, np.float64))
    # The payload's attitude at the IMU samples: the bus attitude through the rigging.
    rpy_i = np.stack([np.interp(ti, tb, ang[:, i]) for i in range(3)], -1)
    C_nb = _dcm_from_rpy(rpy_i) @ C_rig
    dt = np.diff(ti, prepend=ti[0])
    inside = ti > t0
    dv_n = np.einsum("kij,kj->ki", C_nb, dv) + np.array([0.0, 0.0, 9.80665]) * dt[:, None]
    dv_n[~inside] = 0.0
    A = np.einsum("kij,kjl->kil", C_nb, _skew(dv))
    A[~inside] = 0.0
    B = C_nb * dt[:, None, None]
    B[~inside] = 0.0
    V_c, A_c, th_c = np.cumsum(dv_n, 0), np.cumsum(A, 0), np.cumsum(dth, 0)
    B_c = np.cumsum(B, 0)
    tj = tb[sel]
    V = np.stack([np.interp(tj, ti, V_c[:, i]) for i in range(3)], -1)
    Aj = np.stack([np.interp(tj, ti, A_c[:, i, j]) for i in range(3) for j in range(3)], -1)
    Aj = Aj.reshape(-1, 3, 3)
    Bj = np.stack([np.interp(tj, ti, B_c[:, i, j]) for i in range(3) for j in range(3)], -1)
    Bj = Bj.reshape(-1, 3, 3)
    h = 0.5 * float(np.median(np.diff(tb)))
    w_b = np.stack(
        [
            (np.interp(tj + h, ti, th_c[:, i]) - np.interp(tj - h, ti, th_c[:, i])) / (2 * h)
            for i in range(3)
        ],
        -1,
    )
    w_a = w_b @ C_rig.T
    C_na = _dcm_from_rpy(ang[sel])
    y = V - vel[sel]
    n = tj.size
    # The velocity nuisance u(t): hat functions on knots every drift_knot_s over the window.
    n_k = max(int(np.ceil((tj[-1] - t0) / drift_knot_s)), 1) + 1
    hat = np.stack([np.interp(tj, np.linspace(t0, tj[-1], n_k), e) for e in np.eye(n_k)], -1)
    H = np.zeros((n, 3, 9))
    H[:, :, 0:3] = C_na @ _skew(w_a)
    H[:, :, 3:6] = Aj
    H[:, :, 6:9] = -Bj
    drift = -(hat[:, None, :, None] * np.eye(3)[None, :, None, :]).reshape(n, 3, 3 * n_k)
    H = np.concatenate([H, drift], axis=2)
    # The sensor's own errors, to first order about the stated offset: a gyro bias or scale
    # error b changes the rate by C_rig b (resp. C_rig diag(w_b) s), the swing by
    # -C_na [r x] C_rig b; an accelerometer scale error the integrated velocity by
    # sum C_nb diag(dv) s.
    sw = -C_na @ _skew(np.broadcast_to(prior, (n, 3))) @ C_rig
    dvs = np.where(inside[:, None, None], C_nb * dv[:, None, :], 0.0)
    S_c = np.cumsum(dvs, 0)
    Sj = np.stack([np.interp(tj, ti, S_c[:, i, j]) for i in range(3) for j in range(3)], -1)
    extra, sig_extra = [], []
    # The rigging's error phi rotates the payload's rate into the aircraft frame wrongly,
    # w_a -> (I + [phi x]) w_a: the swing changes by C_na [r x] [w_a x] phi, a rotation of
    # the fitted offset by the rigging's error that the data hardly tell from the offset (a
    # yaw error of 2 deg on a 10 m along-track offset: 0.35 m lateral).
    rig_cols = C_na @ _skew(np.broadcast_to(prior, (n, 3))) @ _skew(w_a)
    for cols, sigma in (
        (rig_cols, 0.0 if rigging_sigma_rad is None else rigging_sigma_rad),
        (sw, gyro_bias_sigma_rad_s),
        (sw * w_b[:, None, :], gyro_scale_sigma),
        (-Sj.reshape(-1, 3, 3), accel_scale_sigma),
    ):
        sigma = np.broadcast_to(np.asarray(sigma, np.float64), (3,))
        if np.all(sigma > 0):
            extra.append(cols)
            sig_extra.append(sigma)
    H = np.concatenate([H, *extra], axis=2) if extra else H
    n_x = H.shape[2]
    # Rows averaged over blocks of block_s (the latest sample ending the last block): the
    # gyro's noise in the rate regressor averaged down (docstring: errors in variables).
    m = max(int(round(block_s / float(np.median(np.diff(tj))))), 1)
    if m > 1:
        n_b = n // m
        H = H[n - n_b * m :].reshape(n_b, m, 3, n_x).mean(1)
        y = y[n - n_b * m :].reshape(n_b, m, 3).mean(1)
        tj = tj[n - n_b * m :].reshape(n_b, m).mean(1)
        n = n_b
    H, y = H.reshape(-1, n_x), y.reshape(-1)
    # Priors: the stated offset, the tilt, the accelerometer bias; the velocity nuisance free.
    x0 = np.concatenate([prior, np.zeros(n_x - 3)])
    p_inv = np.diag(
        np.concatenate(
            [
                np.full(3, prior_sigma_m**-2),
                np.full(3, tilt_sigma_rad**-2),
                np.full(3, bias_sigma_m_s2**-2),
                np.full(3 * n_k, 1e-8),
                *(np.asarray(x) ** -2 for x in sig_extra),
            ]
        )
    )

    def solve(var, rows=None, p=p_inv):
        Hr, yr = (H, y) if rows is None else (H[rows], y[rows])
        N = Hr.T @ Hr / var + p
        x = np.linalg.solve(N, Hr.T @ yr / var + p @ x0)
        return x, np.linalg.inv(N)

    x, _ = solve(0.03**2)
    res = (y - H @ x).reshape(n, 3)
    var = float(np.mean(res**2))
    # The white level from consecutive samples; a residual larger than it holds an error the
    # model does not (a wandering bias, a load not rigid in the aircraft): the variance is
    # scaled by that ratio too, which shrinks the fit to the prior where the model fails.
    white2 = 0.5 * float(np.mean(np.diff(res, axis=0) ** 2))
    excess = max(var / max(white2, 1e-12), 1.0)
    var_fit = var * _correlation_time(res) * excess
    # The run-in's own scatter: the offset from each half of the window alone (a prior of
    # 10 m) must agree within the two halves' covariances (chi-square of 3 degrees of freedom
    # on average). A larger disagreement is an error the model does not hold (a poor sensor's
    # in-run bias wandering beyond its datasheet, turbulence at the load station): the data's
    # variance is scaled by it, so the fit moves from the prior only as far as the halves agree.
    first = np.repeat(tj < np.median(tj), 3)
    p_halves = p_inv.copy()
    p_halves[0:3, 0:3] = np.eye(3) * 1e-2
    xa, ca = solve(var_fit, first, p_halves)
    xb, cb = solve(var_fit, ~first, p_halves)
    dx = xa[0:3] - xb[0:3]
    scatter = float(dx @ np.linalg.solve(ca[0:3, 0:3] + cb[0:3, 0:3], dx)) / 3.0
    x, cov = solve(var_fit * max(scatter, 1.0))
    r, cov_r = x[0:3], cov[0:3, 0:3]
    if np.any(np.abs(r - prior) > gate_sigmas * np.sqrt(prior_sigma_m**2 + np.diag(cov_r))):
        return None
    return LoadStation(
        r, cov_r, prior, float(np.sqrt(var)), int(sel.sum()), float(tb[sel][-1] - tb[sel][0])
    )
