"""Coarse alignment from any start: when the heading is known, and the attitude there.

:func:`coarse_align` finds the time from which the main filter can run: the first time at which
the yaw Gaussian-sum bank (:func:`.yaw_gsf.yaw_gsf`) has held its heading sigma below a threshold
for a while (:func:`.yaw_gsf.yaw_converged`), and returns roll, pitch and yaw there with their
1-sigma values, the GPS velocity there and the bank's gyro-bias estimate. A motionless span
(:func:`.noise_id.find_motionless`) gives the bank its initial gyro bias (the mean rate; the
Earth rate, 15 deg/h at most, is left in) and, when it opens the record, its levelling.

The main EKF is then started at ``Alignment.t`` with ``rpy_rad`` and an attitude covariance of
``rpy_sigma_rad**2`` (yaw sigma from the Gaussian sum, the spread of its hypotheses included),
and the smoother carries the solution back to the start of the record.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from .._core.compile import run_program
from .._core.errors import DropWarning
from .._core.state import Imu
from .noise_id import find_motionless
from .yaw_gsf import GsfNoise, GsfResult, yaw_converged, yaw_gsf

__all__ = ["Alignment", "coarse_align"]


class Alignment(NamedTuple):
    """Result of :func:`coarse_align` (SI, radians; attitude ``C_nb = Rz Ry Rx``)."""

    t: float  # s: time from which the heading is known (the main filter's start)
    index: int  # index of the IMU sample at (or just after) t
    rpy_rad: np.ndarray  # (3,) roll, pitch, yaw at t
    rpy_sigma_rad: np.ndarray  # (3,) their 1-sigma
    v_n: np.ndarray  # (3,) m/s NED: GPS velocity interpolated at t
    gyro_bias_b: np.ndarray  # (3,) rad/s body: the bank's weighted gyro-bias estimate at t
    converged: bool  # False: the threshold was never held; values at the smallest yaw sigma
    motionless: tuple[int, int] | None  # IMU sample span used for bias (and levelling), if any
    gsf: GsfResult  # the bank's full output (for plots and diagnostics)


def coarse_align(
    imu: Imu,
    gps_t,
    gps_v_n,
    gps_vel_sigma,
    *,
    yaw_sigma_max_rad: float = 0.05,
    hold_s: float = 5.0,
    n_models: int = 12,
    noise: GsfNoise | None = None,
    motionless: tuple[int, int] | None | bool = True,
    max_rest_speed_m_s: float = 0.5,
    **gsf_kwargs,
) -> Alignment:
    """Heading, roll and pitch from any start, and the time from which they are known.

    Args:
        imu: :class:`~pdpas_jax.Imu` increments, float64.
        gps_t: (K,) fix times, s (the IMU's clock).
        gps_v_n: (K, 3) GPS velocity, NED, m/s ((K, 2) accepted; the down component of
            ``v_n`` is then 0).
        gps_vel_sigma: (K,), (K, 2) or (K, 3) velocity 1-sigma, m/s.
        yaw_sigma_max_rad: heading sigma below which the heading counts as known (default
            0.05 rad, 2.9 deg).
        hold_s: how long the sigma must stay below it, s.
        n_models: number of yaw hypotheses of the bank.
        noise: the bank's :class:`~.yaw_gsf.GsfNoise`.
        motionless: True: look for a motionless span (gyro bias; levelling if it opens the
            record); a ``(start, stop)`` span to use; False/None: none.
        max_rest_speed_m_s: a span found is used only if no GPS speed inside it exceeds this
            (straight, steady flight looks motionless to an IMU).
        **gsf_kwargs: passed to :func:`~.yaw_gsf.yaw_gsf` (``yaw0_rad``, ``gap_s``, ...).

    Returns:
        :class:`Alignment`. When the threshold is never held, ``converged`` is False, the
        values are those at the smallest yaw sigma, and a :class:`DropWarning` says so.
    """
    t_imu = np.asarray(imu.t, np.float64)
    span = None
    if motionless is True:
        span = find_motionless(imu)
    elif motionless:
        span = (int(motionless[0]), int(motionless[1]))
    gv = np.asarray(gps_v_n, np.float64)
    gt = np.asarray(gps_t, np.float64).reshape(-1)
    if span is not None and motionless is True:
        # the IMU cannot tell rest from straight, steady flight: the GPS must show rest too
        inside = (gt >= t_imu[span[0]]) & (gt <= t_imu[span[1] - 1])
        if not inside.any() or np.max(np.linalg.norm(gv[inside], axis=1)) > max_rest_speed_m_s:
            span = None
    kw = dict(gsf_kwargs)
    if span is not None:
        start, stop = span
        dt = t_imu[stop - 1] - t_imu[start]
        dth = np.asarray(imu.dtheta_b, np.float64)[start + 1 : stop]
        kw.setdefault("gyro_bias_b", dth.sum(axis=0) / dt)
        # the bias is known to its noise over the span, plus a margin for its drift in flight
        kw.setdefault("gyro_bias_sigma_rad_s", 2e-3)
        if t_imu[start] - t_imu[0] < 1.0:  # the span opens the record: level on it
            dv = np.asarray(imu.dv_b, np.float64)[start + 1 : stop].sum(axis=0) / dt
            kw.setdefault(
                "roll_pitch0_rad",
                np.array([np.arctan2(-dv[1], -dv[2]), np.arctan2(dv[0], np.hypot(dv[1], dv[2]))]),
            )
    res = yaw_gsf(imu, gps_t, gps_v_n, gps_vel_sigma, n_models=n_models, noise=noise, **kw)
    verdict = run_program("yaw_converged", yaw_converged, res.t, res.yaw_var,
                          float(yaw_sigma_max_rad), float(hold_s))  # fmt: skip
    converged = bool(verdict.converged)
    if converged:
        k = int(verdict.index)
    else:
        k = int(np.argmin(np.asarray(res.yaw_var)))
        warnings.warn(
            f"the heading sigma never stayed below {np.degrees(yaw_sigma_max_rad):.1f} deg for "
            f"{hold_s:g} s (smallest {np.degrees(np.sqrt(float(res.yaw_var[k]))):.1f} deg at "
            f"t = {float(res.t[k]):.2f} s): the alignment there is used",
            DropWarning,
            stacklevel=2,
        )
    t_k = float(res.t[k])
    rp = np.asarray(res.roll_pitch[k])
    rpy = np.array([rp[0], rp[1], float(res.yaw[k])])
    sig = np.sqrt(np.array([*np.asarray(res.roll_pitch_var[k]), float(res.yaw_var[k])]))
    v_n = np.array([np.interp(t_k, gt, gv[:, i]) for i in range(gv.shape[1])])
    if v_n.size == 2:
        v_n = np.append(v_n, 0.0)
    return Alignment(
        t=t_k,
        index=int(min(np.searchsorted(t_imu, t_k), t_imu.size - 1)),
        rpy_rad=rpy,
        rpy_sigma_rad=sig,
        v_n=v_n,
        gyro_bias_b=np.asarray(res.gyro_bias_b[k]),
        converged=converged,
        motionless=span,
        gsf=res,
    )
