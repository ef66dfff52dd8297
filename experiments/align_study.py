"""Alignment from any start: the yaw Gaussian-sum bank from eight heading starts 45 deg apart.

Records:

* ``px4-log376`` (real PX4 multicopter flight, whole log with its IMU dropouts): no heading
  truth, so the eight starts must agree. Gyro bias from the motionless span before take-off.
* NaveGo's synthetic set (``imu1`` ADIS16405, ``imu2`` ADIS16488), first 150 s, without
  ``ini_align``: errors against ``ref.mat``, and :func:`coarse_align`'s start time and attitude.
  The bank's gyro-bias prior is the set's stated turn-on bias (``gb_sta``).

Targets: every heading start converges (yaw spread at the end <= 2 deg) on each record; NaveGo's
coarse-alignment yaw error <= 5 deg (a few degrees: the GPS-track heading was 113 deg off).

Run: ``python experiments/align_study.py``; writes ``experiments/results/align_study.json``.
"""

import glob
import math
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import scipy.io as sio  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax import (  # noqa: E402
    coarse_align,
    estimate_noise,
    find_motionless,
    yaw_converged,
    yaw_gsf,
)

sys.path.insert(0, str(Path(__file__).parent))
from _common import SHARED, target, write_results  # noqa: E402

STARTS = np.radians(np.arange(0.0, 360.0, 45.0))


def _wrap_deg(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _spread_deg(yaw_rad):
    """(S, N) yaws -> (N,) spread, deg, on the branch of start 0."""
    y = np.degrees(np.unwrap(np.asarray(yaw_rad), axis=1))
    y = y - 360.0 * np.round((y - y[:1]) / 360.0)
    return np.ptp(y, axis=0)


def _convergence(res, s, sigma_deg):
    v = yaw_converged(res.t, res.yaw_var[s], math.radians(sigma_deg), 5.0)
    return float(v.t) if bool(v.converged) else math.nan


def px4():
    folder = SHARED / "px4-log376"
    s = pd.read_csv(glob.glob(str(folder / "*_sensor_combined_0.csv"))[0])
    g = pd.read_csv(glob.glob(str(folder / "*_vehicle_gps_position_0.csv"))[0])
    t0 = s.timestamp.to_numpy()[0]
    t = (s.timestamp.to_numpy() - t0) * 1e-6
    imu = pj.Imu(
        t=t,
        dtheta_b=s[[f"gyro_rad[{i}]" for i in range(3)]].to_numpy()
        * s.gyro_integral_dt.to_numpy()[:, None] * 1e-6,
        dv_b=s[[f"accelerometer_m_s2[{i}]" for i in range(3)]].to_numpy()
        * s.accelerometer_integral_dt.to_numpy()[:, None] * 1e-6,
    )
    gt = (g.timestamp.to_numpy() - t0) * 1e-6
    v = g[["vel_n_m_s", "vel_e_m_s", "vel_d_m_s"]].to_numpy()
    sig = g.s_variance_m_s.to_numpy()
    span = find_motionless(imu)
    noise = estimate_noise(imu)
    bias = np.asarray(imu.dtheta_b)[span[0] + 1 : span[1]].sum(0) / (t[span[1] - 1] - t[span[0]])
    t1 = time.perf_counter()
    res = yaw_gsf(imu, gt, v, sig, yaw0_rad=STARTS, gyro_bias_b=bias, gyro_bias_sigma_rad_s=2e-3)
    wall = time.perf_counter() - t1
    spread = _spread_deg(res.yaw)
    tr = np.asarray(res.t)
    sigma = np.degrees(np.sqrt(np.asarray(res.yaw_var)))
    row = {
        "record": "px4-log376",
        "spread_end_deg": float(spread[-1]),
        "spread_max_after_25s_deg": float(spread[tr > 25.0].max()),
        "yaw_end_deg": float(np.degrees(res.yaw[0, -1])),
        "sigma_end_deg": float(sigma[0, -1]),
        "sigma_min_deg": float(sigma[0].min()),
        "t_conv_10deg_s": [_convergence(res, k, 10.0) for k in range(len(STARTS))],
        "t_conv_2.9deg_s": [_convergence(res, k, 2.9) for k in range(len(STARTS))],
        "motionless_span_s": [float(t[span[0]]), float(t[span[1] - 1])],
        "noise_source": noise.source,
        "noise": noise.as_imu_settings(),
        "wall_s_8_starts": wall,
    }
    return row


def navego(name, seconds=150.0):
    folder = SHARED / "navego-synthetic"

    def load(n):
        return sio.loadmat(folder / f"{n}.mat", squeeze_me=True, struct_as_record=False)[n]

    ref, gnss, m = load("ref"), load("gnss"), load(name)
    n = int(seconds * 200)
    imu = pj.imu_from_rates(np.asarray(m.t[:n]), np.asarray(m.wb[:n]), np.asarray(m.fb[:n]))
    sv = float(np.max(gnss.stdv))
    # The bank's gyro-bias prior: the sensor's stated turn-on bias (NaveGo's ``gb_sta``, what
    # ``import_navego`` writes as ``gyro_turn_on_bias_deg_h``), as the chain's main filter
    # takes it. imu1's is 3 deg/s, 2.6 times the bank's consumer default (1.15 deg/s): with
    # the default the z-bias, observable only in the two turns, lags the truth (1.3 deg/s
    # after the first 50 s straight leg), the heading drifts 95 deg there and the bank ends
    # overconfident (sigma 2.3 deg, error 15-22 deg, the two hypothesis grids 7.7 deg apart).
    turn_on = float(np.max(np.abs(np.asarray(m.gb_sta, np.float64))))
    res = yaw_gsf(
        imu, gnss.t, gnss.vel, sv, yaw0_rad=STARTS, gyro_bias_sigma_rad_s=turn_on
    )
    tr = np.asarray(res.t)
    truth = np.degrees(np.interp(tr, ref.t, np.unwrap(ref.yaw)))
    err = _wrap_deg(np.degrees(np.asarray(res.yaw)) - truth)
    spread = _spread_deg(res.yaw)
    a = coarse_align(imu, gnss.t, gnss.vel, sv, noise=pj.GsfNoise(gyro_bias_sigma_rad_s=turn_on))
    yaw_true = math.degrees(float(np.interp(a.t, ref.t, np.unwrap(ref.yaw))))
    return {
        "record": f"navego-{name}",
        "spread_end_deg": float(spread[-1]),
        "yaw_err_end_deg": float(np.max(np.abs(err[:, -1]))),
        "yaw_err_rms_after_conv_deg": float(
            np.sqrt(np.mean(err[:, tr > (a.t if a.converged else 0.0)] ** 2))),
        "t_conv_2.9deg_s": [_convergence(res, k, 2.9) for k in range(len(STARTS))],
        "align_t_s": a.t,
        "align_converged": a.converged,
        "align_yaw_err_deg": float(_wrap_deg(math.degrees(a.rpy_rad[2]) - yaw_true)),
        "align_sigma_deg": np.degrees(a.rpy_sigma_rad).tolist(),
        "gyro_bias_prior_deg_s": math.degrees(turn_on),
        "align_roll_pitch_err_deg": (np.degrees(a.rpy_rad[:2]) - np.degrees(
            [np.interp(a.t, ref.t, ref.roll), np.interp(a.t, ref.t, ref.pitch)])).tolist(),
    }


def navego_pipeline(name, seconds=150.0):
    """The whole flight chain (``process_drop``, ``kind = "flight"``, ``ini_align`` removed)
    from each of the eight first heading hypotheses: the bank hands its heading to the main
    filter once known, which estimates the gyro biases with every fix; the end yaw must agree.
    (The bank alone, above, is given imu1's stated 3 deg/s turn-on gyro bias as its prior,
    as the chain gives it from the drop's ``gyro_turn_on_bias_deg_h``; with its consumer
    default of 1.15 deg/s it ended 7.7 deg apart over the eight starts.)"""
    import dataclasses
    import warnings

    from pdpas_jax.app import process_drop

    folder = SHARED / "navego-synthetic"
    drop = pj.import_navego(folder, imu=name)
    raw = dict(drop.settings.raw)
    raw["source"] = {
        k: v for k, v in raw.get("source", {}).items() if not k.startswith("ini_align")
    }
    drop = dataclasses.replace(
        drop, settings=dataclasses.replace(drop.settings, kind="flight", raw=raw)
    )
    t0 = float(drop.imu["t"].iloc[0])
    drop = dataclasses.replace(
        drop,
        imu=drop.imu[drop.imu["t"] <= t0 + seconds].reset_index(drop=True),
        gps=drop.gps[drop.gps["t"] <= t0 + seconds].reset_index(drop=True),
    )
    ref = sio.loadmat(folder / "ref.mat", squeeze_me=True, struct_as_record=False)["ref"]
    ends, errs = [], []
    for y0 in STARTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = process_drop(drop, ("best",), progress=None, yaw0_rad=float(y0))
        f = r.frames["best"]
        ends.append(float(f["yaw_deg"].iloc[-1]))
        t_end = float(f["t"].iloc[-1])
        truth = math.degrees(float(np.interp(t_end, ref.t, np.unwrap(ref.yaw))))
        errs.append(float(_wrap_deg(ends[-1] - truth)))
    y = np.radians(np.asarray(ends))[:, None]
    return {
        "record": f"navego-{name} (whole flight chain)",
        "seconds": seconds,
        "spread_end_deg": float(_spread_deg(y)[0]),
        "yaw_end_deg": ends,
        "yaw_err_end_deg": errs,
    }


def main():
    rows = [px4(), navego("imu1"), navego("imu2")]
    chain = navego_pipeline("imu1")
    targets = []
    for r in rows:
        targets.append(target(f"{r['record']}: every heading start converges (yaw spread at the "
                              "end <= 2 deg)", r["spread_end_deg"], 2.0, "deg", True))
    targets.append(target(f"{chain['record']}: every heading start converges (yaw spread at "
                          "the end <= 2 deg)", chain["spread_end_deg"], 2.0, "deg", True))
    for r in rows[1:]:
        targets.append(target(f"{r['record']}: coarse-alignment yaw error (no ini_align)",
                              abs(r["align_yaw_err_deg"]), 5.0, "deg", True))
    for r in rows + [chain]:
        print(r)
    write_results(__file__, targets, records=rows + [chain])


if __name__ == "__main__":
    main()
