"""External study on a real PX4 flight log (``../shared/data/px4-log376``), whole log, dropouts
included: imported with ``pdpas import px4`` into a temporary folder (never into the repo),
loaded with ``allow_gaps=True`` and processed as it comes (``kind = "flight"``).

* all GPS: residuals of the smoothed solution against the fixes it fused (horizontal and
  vertical position, velocity);
* GPS withheld in 10 s windows every 30 s, and in 20 s windows every 60 s: errors against the
  withheld fixes and the 2-sigma coverage of them, per axis. The error is solution minus fix,
  and the solution is tied to the same receiver's fixes on either side of the window, so the
  receiver's slowly varying error (minutes) is common to both and cancels: it is counted in
  neither sigma. The solution's side is its sigma without the absolute floor the best method
  adds for that error (``position_sigma_floor_m`` in the diagnostics, in quadrature), the fix's
  side its stated sigma times the factor the filter's innovations gave its R
  (``gps_noise_scale``). The earlier definition (the floored sigma and the stated fix sigma:
  the common error counted twice) is reported beside it (``coverage_2sigma_stated_pct``);
* eight first heading hypotheses 45 deg apart (``process_drop(..., yaw0_rad=...)``): the yaw
  spread at the end;
* NaveGo's synthetic set without its stated alignment (``ini_align`` removed, processed as a
  flight): yaw error at the end against ``ref.mat``.

The fixes' latency: the flight chain moves the fixes to their measurement times by the
latency it estimates from the record (``pdpas_jax.app._latency``: PX4 stamps a fix when its
driver parsed it). Every error above is against the fix at its stamp, as logged (the targets);
the same against the fix at its estimated measurement time is beside it
(``..._at_measurement``), since a solution aligned in time with the IMU differs from the
stamped fixes by the speed times the latency.

The flight chain scales its IMU process noise from the record's own withheld fixes
(``gps_noise_scale.process_noise`` in the diagnostics, quoted in ``all_gps``); in the withheld
runs that check sees only the fixes left, in windows of its own placed inside uninterrupted
fixes (so never across the study's windows).

The log's licence (BSD 3-clause, Lorenz Meier; ``../shared/data/px4-log376/LICENSE``) travels
with everything derived from it: the results JSON quotes it in ``data_licence``.

Run: ``python experiments/external_px4.py [--quick]``; writes
``experiments/results/external_px4.json``.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import process_drop  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import SHARED, target, target_range, write_results  # noqa: E402

LOG = SHARED / "px4-log376"
YAWS_DEG = np.arange(0.0, 360.0, 45.0)


def data_licence() -> dict:
    text = (LOG / "LICENSE").read_text()
    return {
        "source": "PX4 flight log 376, Toothsmile/ecl (fork of PX4/ecl), "
        "EKF/matlab/EKF_replay/TestData/csv_data/, commit "
        "61fe66dd8655bdde72b74e170d43c7e02f51adeb",
        "licence": "BSD 3-clause",
        "notice": text,
    }


def import_log(out: Path, log: Path = LOG) -> Path:
    """``pdpas import px4 LOG --out OUT`` (the CLI's own code path)."""
    from pdpas_jax.app import main

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["import", "px4", str(log), "--out", str(out)])
    if rc:
        raise RuntimeError(f"pdpas import px4 failed ({rc})")
    return out


def load(folder: Path, t_end_s: float | None = None) -> pj.Drop:
    """The imported flight, optionally cut to its first ``t_end_s`` seconds."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        drop = pj.load_drop(folder, allow_gaps=True)
    if t_end_s is not None:
        t0 = float(drop.imu["t"].iloc[0])
        imu = drop.imu[drop.imu["t"] <= t0 + t_end_s].reset_index(drop=True)
        gps = drop.gps[drop.gps["t"] <= t0 + t_end_s].reset_index(drop=True)
        drop = dataclasses.replace(drop, imu=imu, gps=gps)
    return drop


def windows(t0: float, t1: float, duration: float, period: float) -> list[tuple[float, float]]:
    """``[a, a + duration)`` with ``a = t0 + k * period``, k = 1, 2, ... (pj.withhold_gps's)."""
    out, a = [], t0 + period
    while a + duration <= t1:
        out.append((a, a + duration))
        a += period
    return out


def run(drop: pj.Drop, withheld=(), yaw0_deg: float = 0.0) -> dict:
    """Process with the fixes inside ``withheld`` removed; errors against the fixes used
    (``used``) and the withheld ones (``withheld``), per fix."""
    gps = drop.gps
    t = gps["t"].to_numpy()
    out_mask = np.zeros(len(gps), bool)
    for a, b in withheld:
        out_mask |= (t >= a) & (t < b)
    d = dataclasses.replace(drop, gps=gps[~out_mask].reset_index(drop=True))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = process_drop(d, ("best",), progress=None, yaw0_rad=math.radians(yaw0_deg))
    f = r.frames["best"]
    tt = f["t"].to_numpy() - r.drop.epoch
    origin = pj.origin_of(r.drop)
    diag = r.summary["methods"]["best"]["diagnostics"]

    def errors(mask):
        g = gps[mask & (t > tt[0] + 0.2) & (t < tt[-1])]
        if not len(g):
            return None
        gt = g["t"].to_numpy()
        ned = np.asarray(
            pj.geodetic_to_ned(
                np.deg2rad(g["lat_deg"].to_numpy()),
                np.deg2rad(g["lon_deg"].to_numpy()),
                g["h_m"].to_numpy(),
                origin,
            )
        ).reshape(-1, 3)
        sol = np.column_stack([np.interp(gt, tt, f[c]) for c in "ned"])
        vel = np.column_stack([np.interp(gt, tt, f[c]) for c in ("vn", "ve", "vd")])
        sig = np.column_stack([np.interp(gt, tt, f[f"sigma_{c}"]) for c in "ned"])
        ps = g["pos_sigma_m"].to_numpy() if "pos_sigma_m" in g else np.full(len(g), 3.0)
        pds = g["pos_sigma_d_m"].to_numpy() if "pos_sigma_d_m" in g else ps
        fix_sig = np.column_stack([ps, ps, pds])
        e = sol - ned
        # The same against the fixes at their measurement times: the stamp less the latency
        # the run estimated (``gps_latency``; 0 where none was significant)
        lag = float((diag.get("gps_latency") or {}).get("latency_s", 0.0))
        e_meas = np.column_stack([np.interp(gt - lag, tt, f[c]) for c in "ned"]) - ned
        vel_meas = np.column_stack([np.interp(gt - lag, tt, f[c]) for c in ("vn", "ve", "vd")])
        # Coverage of solution minus withheld fix (module docstring): the receiver's slowly
        # varying error is in both (the solution is tied to the neighbouring fixes of the same
        # receiver), so it is counted in neither: the solution's sigma without the absolute
        # floor and the fix's fix-to-fix sigma, the stated one scaled as the filter's R was.
        floor = np.asarray(diag.get("position_sigma_floor_m", 0.0), np.float64)  # (3,) n, e, d
        factor = diag.get("gps_noise_scale", {}).get("position_sigma_factor", 1.0)
        rel = np.sqrt(np.maximum(sig**2 - floor**2, 0.0))
        within = np.abs(e) <= 2.0 * np.hypot(rel, factor * fix_sig)
        return {
            "t": gt,
            "horiz": np.hypot(e[:, 0], e[:, 1]),
            "vert": np.abs(e[:, 2]),
            "vel": np.linalg.norm(vel - g[["vn", "ve", "vd"]].to_numpy(), axis=1),
            "horiz_at_measurement": np.hypot(e_meas[:, 0], e_meas[:, 1]),
            "vel_at_measurement": np.linalg.norm(vel_meas - g[["vn", "ve", "vd"]].to_numpy(),
                                                 axis=1),  # fmt: skip
            "latency_s": lag,
            "within_2sigma": within,
            # the earlier definition: the floored sigma and the stated fix sigma (the
            # receiver's correlated error counted twice)
            "within_2sigma_stated": np.abs(e) <= 2.0 * np.hypot(sig, fix_sig),
        }

    return {
        "used": errors(~out_mask),
        "withheld": errors(out_mask),
        "yaw_end_deg": float(f["yaw_deg"].iloc[-1]),
        "summary": r.summary,
        "frame": f,
    }


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


def withheld_stats(res: dict, spans=(), t0: float = 0.0) -> dict:
    """Errors against the withheld fixes, pooled and per window (``spans``: the windows,
    ``t0``: the record's start, for the windows' times in the output)."""
    w = res["withheld"]

    def stats(m):
        return {
            "n_withheld_fixes": int(m.sum()),
            "max_horiz_m": float(w["horiz"][m].max()),
            "max_vert_m": float(w["vert"][m].max()),
            "rms_horiz_m": rms(w["horiz"][m]),
            "max_horiz_at_measurement_m": float(w["horiz_at_measurement"][m].max()),
            "rms_horiz_at_measurement_m": rms(w["horiz_at_measurement"][m]),
            "coverage_2sigma_pct": float(100.0 * w["within_2sigma"][m].mean()),
            "coverage_2sigma_stated_pct": float(100.0 * w["within_2sigma_stated"][m].mean()),
        }

    out = stats(np.ones(len(w["t"]), bool))
    per = []
    for a, b in spans:
        m = (w["t"] >= a) & (w["t"] < b)
        if m.any():
            per.append(dict(stats(m), span_s=[a - t0, b - t0]))
    if per:
        out["per_window"] = per
    return out


def yaw_spread_deg(yaws_deg) -> float:
    y = np.asarray(yaws_deg, np.float64)
    y = y[0] + (y - y[0] + 180.0) % 360.0 - 180.0
    return float(np.ptp(y))


def navego_without_alignment(imu: str = "imu1", seconds: float | None = 300.0) -> dict:
    """NaveGo's set with ``ini_align`` removed, processed as a flight: yaw error at the end."""
    import scipy.io as sio

    folder = SHARED / "navego-synthetic"
    drop = pj.import_navego(folder, imu=imu)
    raw = dict(drop.settings.raw)
    src = {k: v for k, v in raw.get("source", {}).items() if not k.startswith("ini_align")}
    raw["source"] = src
    settings = dataclasses.replace(drop.settings, kind="flight", raw=raw)
    drop = dataclasses.replace(drop, settings=settings)
    if seconds is not None:
        t0 = float(drop.imu["t"].iloc[0])
        drop = dataclasses.replace(
            drop,
            imu=drop.imu[drop.imu["t"] <= t0 + seconds].reset_index(drop=True),
            gps=drop.gps[drop.gps["t"] <= t0 + seconds].reset_index(drop=True),
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = process_drop(drop, ("best",), progress=None)
    f = r.frames["best"]
    ref = sio.loadmat(folder / "ref.mat", squeeze_me=True, struct_as_record=False)["ref"]
    tt = f["t"].to_numpy()
    yaw_true = np.degrees(np.interp(tt, np.asarray(ref.t), np.unwrap(np.asarray(ref.yaw))))
    err = (f["yaw_deg"].to_numpy() - yaw_true + 180.0) % 360.0 - 180.0
    half = tt > tt[0] + 0.5 * (tt[-1] - tt[0])
    return {
        "record": f"navego-{imu} without ini_align (as a flight)",
        "seconds": seconds,
        "yaw_err_end_deg": float(abs(err[-1])),
        "yaw_err_rms_second_half_deg": rms(err[half]),
        "alignment": r.summary.get("alignment"),
    }


def main(argv=None) -> int:
    quick = "--quick" in (argv or sys.argv[1:])
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = import_log(Path(tmp) / "px4-log376")
        drop = load(folder)
    t0, t1 = float(drop.imu["t"].iloc[0]), float(drop.imu["t"].iloc[-1])
    base = run(drop)
    u = base["used"]
    all_gps = {
        "rms_horiz_m": rms(u["horiz"]),
        "rms_vert_m": rms(u["vert"]),
        "rms_vel_m_s": rms(u["vel"]),
        "max_horiz_m": float(u["horiz"].max()),
        "gps_latency": base["summary"]["methods"]["best"]["diagnostics"].get("gps_latency"),
        "rms_horiz_at_measurement_m": rms(u["horiz_at_measurement"]),
        "rms_vel_at_measurement_m_s": rms(u["vel_at_measurement"]),
        "gate_lifted": base["summary"]["methods"]["best"]["diagnostics"]["gate_lifted"],
        "alignment": base["summary"]["alignment"],
        "noise_model": base["summary"]["noise_model"],
        "imu_gaps": base["summary"]["imu_gaps"],
        "gyro_bias_deg_h": base["summary"]["methods"]["best"]["fitted"]["gyro_bias_deg_h"],
        "gps_noise_scale": base["summary"]["methods"]["best"]["diagnostics"].get("gps_noise_scale"),
    }
    print("all GPS:", {k: v for k, v in all_gps.items() if not isinstance(v, (dict, list))})
    w10 = windows(t0, t1, 10.0, 30.0)
    w20 = windows(t0, t1, 20.0, 60.0)
    r10 = withheld_stats(run(drop, w10), w10, t0)
    r20 = withheld_stats(run(drop, w20), w20, t0)
    for name, r in (("10 s windows", r10), ("20 s windows", r20)):
        print(f"{name}:", {k: v for k, v in r.items() if k != "per_window"})
        for p in r.get("per_window", []):
            print("   ", p)
    yaws = [base["yaw_end_deg"]]
    for y in YAWS_DEG[1:] if not quick else YAWS_DEG[4:5]:
        yaws.append(run(drop, yaw0_deg=float(y))["yaw_end_deg"])
    spread = yaw_spread_deg(yaws)
    print("yaw at the end per start:", yaws, "spread", spread)
    nav = navego_without_alignment(seconds=150.0 if quick else 300.0)
    print("NaveGo without ini_align:", nav)
    w = w10 + w20
    targets = [
        target("all GPS: horizontal residual RMS", all_gps["rms_horiz_m"], 0.8, "m", True),
        target("all GPS: velocity residual RMS", all_gps["rms_vel_m_s"], 0.2, "m/s", True),
        target("every heading start converges: yaw spread at the end", spread, 2.0, "deg", True),
        target("10 s windows: max horizontal error", r10["max_horiz_m"], 2.5, "m", True),
        target("20 s windows: max horizontal error", r20["max_horiz_m"], 6.0, "m", True),
        target(
            "withheld windows: max vertical error",
            max(r10["max_vert_m"], r20["max_vert_m"]),
            2.0,
            "m",
            True,
        ),
        # Two targets, not their mean: a coverage far too low in one set of windows is not
        # made honest by one too high in the other.
        target_range(
            "10 s windows: 2-sigma coverage of the withheld fixes",
            r10["coverage_2sigma_pct"],
            80,
            99.5,
            "%",
        ),
        target_range(
            "20 s windows: 2-sigma coverage of the withheld fixes",
            r20["coverage_2sigma_pct"],
            80,
            99.5,
            "%",
        ),
        target(
            "NaveGo imu1 without ini_align: yaw error at the end",
            nav["yaw_err_end_deg"],
            2.0,
            "deg",
            True,
        ),
    ]
    write_results(
        __file__,
        targets,
        data_licence=data_licence(),
        quick=quick,
        all_gps=all_gps,
        windows_10s=dict(r10, spans_s=[(a - t0, b - t0) for a, b in w10]),
        windows_20s=dict(r20, spans_s=[(a - t0, b - t0) for a, b in w20]),
        withheld_spans_count=len(w),
        yaw_starts_deg=YAWS_DEG.tolist() if not quick else [0.0, 180.0],
        yaw_end_deg=yaws,
        navego=nav,
        wall_s=time.perf_counter() - t_start,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
