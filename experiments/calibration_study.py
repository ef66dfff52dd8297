"""Calibration study: calibrate one IMU unit on some of its drops, process its other drops.

A unit is the simulator's physical IMU (``simulate_drop(..., unit_seed=U)``): every drop of it
shares the unit's scale factors, misalignments and mean turn-on bias; each drop's own seed
draws the run-to-run turn-on residual (``UNIT_RUN_TO_RUN_FRACTION`` of the preset's turn-on
sigma), the in-run bias (Gauss-Markov, random walk, thermal warm-up and cycle) and the noise.

Then ``calibrate_unit`` (what ``pdpas calibrate`` runs) on the calibration drops, and the best
method on every evaluation drop three times: uncalibrated (``pdpas process``), with the
estimated unit (``pdpas process --calibration UNIT.toml``: ``process_drop(calibration=...)``)
and, as the ceiling of what any calibration can give, with the unit's TRUE repeatable errors
(scale factors, misalignments, mean turn-on bias; run-to-run spread from the simulator).
Targets (issue 15): the calibrated pre-GPS (exit to GPS acquisition) horizontal position RMS
<= 0.7x the uncalibrated, per grade (median over the evaluation drops); for paper grade the
calibrated pre-GPS RMS <= 3 m horizontal and vertical (median); the calibration of the
drops within 30 s warm.

Why the simulator's true unit buys little (the ceiling ~1.0x): each row also records how far
the UNCALIBRATED best method's own scale-factor states (27-state filter + smoother, datasheet-
class priors) land from the unit's true scale factors, against the prior, and the unit's
errors against that prior (``unit_over_prior``). Where the unit's errors sit inside the
filter's priors, the filter absorbs them drop by drop and what is left before GPS is the
drop's own in-run bias and noise, which no unit file knows. ``--amplify K``: a unit whose
repeatable errors are K times the simulator's draw (the recorded increments of every drop of
the unit multiplied by ``I + (K - 1) (S + M)``, the same for each drop; the true unit is the
exact product): a unit outside its datasheet, the case a calibration exists for. The
amplified unit is a what-if on the simulator's drops, not a claim about any real unit.

Measured (``--eval 4 --amplify 1 3``, results/calibration_study.json): the simulator's unit is
inside the filter's priors (scale factors 0.13-0.65 of the class's 2 %; one accelerometer
misalignment entry 2.4x the 10 mrad prior, whose symmetric half the filter's 3 triad-rotation
states cannot hold), and the true unit buys 1.04x (paper) / 0.90x (consumer) horizontally; at
3x the true unit buys 0.90x / 0.63x, so a calibration pays where the unit is outside its
datasheet. The estimated unit now reaches that ceiling: 1.05x / 0.90x, and 0.79x / 0.85x at
3x (its scale factors are prior-dominated: per drop 0.46-0.99 of the prior). Before, two paper
drops came out 5-9 m off calibrated (uncalibrated 1.3-2.1 m), 1.99x over the four: the Allan
floors of the drops' 2-4 s motionless spans read the white noise's own scatter as a gyro bias
instability of 530-2050 deg/h (datasheet 180); ``pdpas calibrate`` now reads a floor only
where it stands clear of the white-noise line (``span_noise``), so those spans leave the
datasheet figure in place.

Run: ``python experiments/calibration_study.py [--grades paper consumer] [--cal 4] [--eval 3]
[--amplify 1 3]``. Writes ``experiments/results/calibration_study.json``.
"""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import calibration as cal  # noqa: E402
import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import UnitCalibration, calibrate_unit, process_drop, unit_toml  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import target, write_results  # noqa: E402

RUN_TO_RUN = 0.25  # the simulator's UNIT_RUN_TO_RUN_FRACTION (pdpas_jax._sim._sensor_models)


def _errors(scale, misalign):
    return np.diag(np.asarray(scale)) + np.asarray(misalign)


def amplified(u, k: float):
    """The unit ``u`` (``truth["unit"]``) with its scale factors and misalignments made ``k``
    times larger, and the (3, 3) matrices ``(D_g, D_a)`` that do it to recorded increments:
    ``measured' = (I + D) measured``, ``D = (k - 1) (S + M)``; the new unit's error matrix is
    the exact product ``(I + D)(I + S + M) - I``."""
    eye = np.eye(3)
    out, mats = {}, []
    for c in ("gyro", "accel"):
        E = _errors(getattr(u, f"{c}_scale"), getattr(u, f"{c}_misalign"))
        D = (k - 1.0) * E
        E2 = (eye + D) @ (eye + E) - eye
        out[f"{c}_scale"] = np.diag(E2).copy()
        out[f"{c}_misalign"] = E2 - np.diag(np.diag(E2))
        mats.append(D)
    return u._replace(**out), mats


def amplify_drop(drop, mats):
    """The drop with its recorded increments multiplied by ``I + D`` (``amplified``)."""
    if mats is None:
        return drop
    imu = drop.imu.copy()
    _, w, f = drop.imu_arrays()
    ang, spf = list(imu.columns[1:4]), list(imu.columns[4:7])  # t, then the two triads
    if not (np.array_equal(imu[ang].to_numpy(np.float64), w)
            and np.array_equal(imu[spf].to_numpy(np.float64), f)):  # fmt: skip
        raise ValueError(f"{drop.name}: imu columns are not t, angular triad, specific force")
    for cols, x, D in ((ang, w, mats[0]), (spf, f, mats[1])):
        imu[cols] = x + x @ D.T
    return dataclasses.replace(drop, imu=imu)


def true_unit(grade: str, truth: dict, u=None) -> UnitCalibration:
    """The unit's true repeatable errors as a unit file would hold them (the ceiling)."""
    u = truth["unit"] if u is None else u
    s = pj.IMU_PRESETS[grade].si()
    nan3, z = np.full(3, np.nan), np.zeros(3)
    return UnitCalibration(
        "truth", [], [], u.gyro_turn_on, z, np.full(3, RUN_TO_RUN * s.gyro_turn_on),
        u.accel_turn_on, z, np.full(3, RUN_TO_RUN * s.accel_turn_on), nan3, nan3, nan3, nan3,
        u.gyro_scale, z, u.accel_scale, z, gyro_misalign=u.gyro_misalign,
        gyro_misalign_sigma=np.zeros((3, 3)), accel_misalign=u.accel_misalign,
        accel_misalign_sigma=np.zeros((3, 3)),
    )  # fmt: skip


def pre_gps_error(drop, unit=None, full=False):
    """Horizontal and vertical position RMS, exit to GPS acquisition, of the best method
    (``full``: and the result)."""
    res = process_drop(drop, ("best",), progress=None, calibration=unit)
    ph = res.errors["best"]["truth"]["phases"]["exit_to_gps"]
    out = ph["pos_horiz_m"]["rms"], ph["pos_vert_m"]["rms"]
    return (*out, res) if full else out


def _off(m):
    return np.asarray([m[i, j] for i, j in cal.OFF_DIAGONAL])


def study(grade: str, n_cal: int, n_eval: int, unit_seed: int, seed0: int, k: float = 1.0) -> dict:
    t0 = time.perf_counter()
    sims = [
        pj.simulate_drop("cds", grade, seed=seed0 + i, duration="short", unit_seed=unit_seed)
        for i in range(n_cal + n_eval)
    ]
    t_sim = time.perf_counter() - t0
    truth_unit, mats = sims[0].truth["unit"], None
    if k != 1.0:
        truth_unit, mats = amplified(truth_unit, k)
    drops = [amplify_drop(s.drop, mats) for s in sims]
    cal_drops = drops[:n_cal]
    name = f"{grade}-unit-{unit_seed}" + ("" if k == 1.0 else f"-x{k:g}")
    prior = pj.SensorPrior.from_datasheet_class(
        drops[0].settings.gyro_bias_instability_deg_h, drops[0].settings.accel_bias_instability_mg
    )
    prior_scale = np.array([prior.gyro_scale] * 3 + [prior.accel_scale] * 3)
    true_scale = np.concatenate([truth_unit.gyro_scale, truth_unit.accel_scale])
    t0 = time.perf_counter()
    u = calibrate_unit(cal_drops, unit=name)
    cold = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    u = calibrate_unit(cal_drops, unit=name)
    warm, warm_cpu = time.perf_counter() - t0, time.process_time() - c0
    print(unit_toml(u))
    rows = []
    for s, drop in zip(sims[n_cal:], drops[n_cal:], strict=True):
        h0, v0, res = pre_gps_error(drop, full=True)
        h1, v1 = pre_gps_error(drop, u)
        h2, v2 = pre_gps_error(drop, true_unit(grade, s.truth, truth_unit))
        # the uncalibrated best method's own scale-factor estimate (gyro x y z, accel x y z)
        sf = res.solutions["best"].fitted.get("scale_factor_ppm")
        est = None if sf is None else np.asarray(sf["value"]) * 1e-6
        rows.append({"drop": drop.name, "uncal_h_m": h0, "uncal_v_m": v0, "cal_h_m": h1,
                     "cal_v_m": v1, "true_unit_h_m": h2, "true_unit_v_m": v2,
                     "filter_scale_err_over_prior": None if est is None else
                     (np.abs(est - true_scale) / prior_scale).tolist(),
                     "filter_scale_sigma_over_prior": None if sf is None else
                     (np.asarray(sf["sigma"]) * 1e-6 / prior_scale).tolist()})  # fmt: skip
        print(grade, k, rows[-1])

    def med(key):
        return float(np.median([r[key] for r in rows]))

    def ratio(a, b):
        return float(np.median([r[a] / r[b] for r in rows]))

    deg_h = np.pi / 180 / 3600
    mis_prior = np.array([prior.gyro_misalign_rad, prior.accel_misalign_rad])
    return {
        "grade": grade,
        "amplify": k,
        "unit_seed": unit_seed,
        "filter_prior": prior._asdict(),
        # the unit's errors over the filter's (datasheet-class) prior sigma: scale factors
        # gyro x y z, accel x y z; misalignments: the largest off-diagonal entry per triad
        "unit_scale_over_prior": (np.abs(true_scale) / prior_scale).tolist(),
        "unit_misalign_over_prior": (np.array([
            np.max(np.abs(truth_unit.gyro_misalign)), np.max(np.abs(truth_unit.accel_misalign))
        ]) / mis_prior).tolist(),  # fmt: skip
        "median_filter_scale_err_over_prior": float(np.median(
            [r["filter_scale_err_over_prior"] for r in rows if r["filter_scale_err_over_prior"]]
        )) if any(r["filter_scale_err_over_prior"] for r in rows) else None,  # fmt: skip
        "rows": rows,
        "ratio_h": ratio("cal_h_m", "uncal_h_m"),
        "ratio_v": ratio("cal_v_m", "uncal_v_m"),
        "ceiling_ratio_h": ratio("true_unit_h_m", "uncal_h_m"),
        "ceiling_ratio_v": ratio("true_unit_v_m", "uncal_v_m"),
        "cal_h_m": med("cal_h_m"),
        "cal_v_m": med("cal_v_m"),
        "uncal_h_m": med("uncal_h_m"),
        "uncal_v_m": med("uncal_v_m"),
        "calibrate_cold_s": cold,
        "calibrate_warm_s": warm,
        "calibrate_warm_cpu_s": warm_cpu,
        "simulate_s": t_sim,
        "fit": {k: v for k, v in u.fit.items() if k != "seconds"},
        "scale_err_ppm": {
            "gyro": ((u.gyro_scale - truth_unit.gyro_scale) * 1e6).tolist(),
            "gyro_sigma": (u.gyro_scale_sigma * 1e6).tolist(),
            "accel": ((u.accel_scale - truth_unit.accel_scale) * 1e6).tolist(),
            "accel_sigma": (u.accel_scale_sigma * 1e6).tolist(),
        },
        "misalign_err_mrad": {
            "gyro": (_off(u.gyro_misalign - truth_unit.gyro_misalign) * 1e3).tolist(),
            "gyro_sigma": (_off(u.gyro_misalign_sigma) * 1e3).tolist(),
            "accel": (_off(u.accel_misalign - truth_unit.accel_misalign) * 1e3).tolist(),
            "accel_sigma": (_off(u.accel_misalign_sigma) * 1e3).tolist(),
            "order": [list(x) for x in cal.OFF_DIAGONAL],
        },
        "turn_on_err": {
            "gyro_deg_h": ((u.gyro_turn_on - truth_unit.gyro_turn_on) / deg_h).tolist(),
            "accel_mg": ((u.accel_turn_on - truth_unit.accel_turn_on) / 9.80665e-3).tolist(),
            "accel_spread_mg": (u.accel_turn_on_spread / 9.80665e-3).tolist(),
        },
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--grades", nargs="+", default=["paper", "consumer"])
    ap.add_argument("--cal", type=int, default=4, help="calibration drops per unit")
    ap.add_argument("--eval", type=int, default=3, help="evaluation drops per unit")
    ap.add_argument("--unit-seed", type=int, default=11)
    ap.add_argument("--amplify", type=float, nargs="+", default=[1.0],
                    help="unit error multipliers (1: the simulator's unit)")  # fmt: skip
    args = ap.parse_args()
    results = [study(g, args.cal, args.eval, args.unit_seed, 100, k)
               for k in args.amplify for g in args.grades]  # fmt: skip
    targets = []
    for r in results:
        g = r["grade"] if r["amplify"] == 1.0 else f"{r['grade']}_x{r['amplify']:g}"
        targets.append(target(f"{g}_pre_gps_h_cal_over_uncal", r["ratio_h"], 0.7, "x", True))
        if g == "paper":  # the targets: the simulator's own unit
            targets.append(target("paper_pre_gps_h_cal", r["cal_h_m"], 3.0, "m", True))
            targets.append(target("paper_pre_gps_v_cal", r["cal_v_m"], 3.0, "m", True))
        targets.append(
            target(f"{g}_calibrate_{args.cal}_drops_warm", r["calibrate_warm_s"], 30.0, "s", True)
        )
    write_results(__file__, targets, results=results, run_to_run=RUN_TO_RUN)


if __name__ == "__main__":
    main()
