"""GPS latency study: the flight chain's estimate of its fixes' latency (``pdpas_jax.app._latency``)
on a record with truth, where the latency is known because it is put there.

NaveGo's synthetic set (``../shared/data/navego-synthetic``, made by another team: an IMU, a GNSS
receiver and the true trajectory, ``ref.mat``), imu1, 300 s, processed as a flight (its
``ini_align`` removed, as ``external_px4.py`` does): its fixes are stamped at measurement, so a
latency ``L`` is added to their stamps (``t + L``: a log that stamps the fix ``L`` s after the
receiver measured it). Per latency, with the correction (the product) and without it (the fixes
fused at their stamps, ``process_drop(..., gps_latency_s=0)``): the latency estimated and the
errors of the smoothed solution against the truth (horizontal and vertical position RMS,
velocity RMS), and the velocity fixes the gate rejected. Also the estimate on the real PX4 log
376 (no truth; BSD 3-clause, Lorenz Meier, ``../shared/data/px4-log376/LICENSE``).

Run: ``python experiments/latency_study.py``; writes ``experiments/results/latency_study.json``.
"""

from __future__ import annotations

import dataclasses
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
from _common import SHARED, target, write_results  # noqa: E402
from external_px4 import data_licence, import_log, load  # noqa: E402

LATENCIES_S = (0.0, 0.1, 0.25)
SECONDS = 300.0


def navego_flight(latency_s: float) -> pj.Drop:
    """NaveGo imu1 as a flight, its first SECONDS s, the fixes stamped ``latency_s`` late."""
    drop = pj.import_navego(SHARED / "navego-synthetic", imu="imu1")
    raw = dict(drop.settings.raw)
    raw["source"] = {k: v for k, v in raw.get("source", {}).items()
                     if not k.startswith("ini_align")}  # fmt: skip
    drop = dataclasses.replace(drop, settings=dataclasses.replace(drop.settings, kind="flight",
                                                                  raw=raw))  # fmt: skip
    t0 = float(drop.imu["t"].iloc[0])
    gps = drop.gps[drop.gps["t"] <= t0 + SECONDS].reset_index(drop=True)
    gps = gps.assign(t=gps["t"] + latency_s)
    return dataclasses.replace(
        drop, imu=drop.imu[drop.imu["t"] <= t0 + SECONDS].reset_index(drop=True), gps=gps
    )


def errors(drop: pj.Drop, correct: bool) -> dict:
    """Process ``drop`` (best method), with or without the latency correction; errors against
    its truth over the whole record."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = process_drop(drop, ("best",), progress=None, gps_latency_s=None if correct else 0.0)
    f = r.frames["best"]
    truth = r.drop.truth
    t, tt = f["t"].to_numpy() - r.drop.epoch, truth["t"].to_numpy()
    m = (t >= tt[0]) & (t <= tt[-1])
    d = {c: f[c].to_numpy()[m] - np.interp(t[m], tt, truth[c].to_numpy()) for c in
         ("n", "e", "d", "vn", "ve", "vd")}  # fmt: skip
    diag = r.summary["methods"]["best"]["diagnostics"]
    lat = diag.get("gps_latency") or {}
    return {
        "latency_estimated_s": float(lat.get("latency_s", 0.0)) if correct else None,
        "horiz_rms_m": float(np.sqrt(np.mean(d["n"] ** 2 + d["e"] ** 2))),
        "vert_rms_m": float(np.sqrt(np.mean(d["d"] ** 2))),
        "vel_rms_m_s": float(np.sqrt(np.mean(d["vn"] ** 2 + d["ve"] ** 2 + d["vd"] ** 2))),
        "velocity_fixes_rejected": int(diag["gps_fixes_offered"] - diag["gps_velocity_updates"]),
        "passes": lat.get("passes"),
    }


def main() -> int:
    t_start = time.perf_counter()
    rows, targets = [], []
    for lag in LATENCIES_S:
        drop = navego_flight(lag)
        with_c, without = errors(drop, True), errors(drop, False)
        rows.append({"latency_s": lag, "corrected": with_c, "as_stamped": without})
        print(f"latency {lag:.2f} s: estimated {with_c['latency_estimated_s']:.3f} s; "
              f"horiz RMS {with_c['horiz_rms_m']:.3f} (as stamped {without['horiz_rms_m']:.3f}) m, "
              f"vel RMS {with_c['vel_rms_m_s']:.3f} ({without['vel_rms_m_s']:.3f}) m/s, rejected "
              f"{with_c['velocity_fixes_rejected']} ({without['velocity_fixes_rejected']})",
              flush=True)  # fmt: skip
        miss = abs(with_c["latency_estimated_s"] - lag)
        targets.append(target(f"NaveGo, fixes {lag:.2f} s late: latency estimate error", miss,
                              0.02, "s", True))  # fmt: skip
        targets.append(target(f"NaveGo, fixes {lag:.2f} s late: horizontal RMS corrected / as "
                              "stamped", with_c["horiz_rms_m"] / without["horiz_rms_m"], 1.0,
                              "x", True))  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        px4 = load(import_log(Path(tmp) / "px4-log376"))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = process_drop(px4, ("best",), progress=None)
    px4_lat = r.summary["methods"]["best"]["diagnostics"].get("gps_latency")
    print("PX4 log 376:", {k: v for k, v in (px4_lat or {}).items() if k != "passes"})
    write_results(
        "latency_study", targets, rows=rows, px4_log376=px4_lat, data_licence=data_licence(),
        seconds=SECONDS, wall_s=time.perf_counter() - t_start,
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
