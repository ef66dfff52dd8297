"""The operational (real-time) estimator on flights: ``pdpas replay``'s numbers, measured.

* PX4 log 376, the real flight, whole (``../shared/data/px4-log376``, imported with ``pdpas
  import px4`` into a temporary folder, never into the repo; its two logger dropouts, 5.8 s in
  all, bridged as ``pdpas process`` does): the real-time track against the smoothed solution
  of ``pdpas process`` (best method, fixes at their stamps on both sides), the fixes taken and
  rejected, the share of samples whose difference from the smoothed solution lies within 3 of
  the real-time sigma; the same replay without the covariance growth over the dropouts.
* NaveGo's synthetic flight (imu1, its first 300 s, truth in ``ref.mat``) with its fixes
  stamped 0.25 s late (a logger's delay): the replay at the true stamps, at the late stamps,
  and at the late stamps with the latency stated (``fix_delay_s``: each fix fused at its
  measurement time, the filter 0.25 s behind the newest sample, its output predicted
  forward); the horizontal RMS against truth of the filtered rows (GPS phase) and of the
  output at each chunk's newest sample.

* ArduPilot DataFlash logs named with ``--ardupilot`` (none ship with the repo or ``../shared``:
  e.g. the ArduCopter 3.1 logs of 2014 in github.com/joeydouglas/dataflash_logs): the replay
  with the receiver's stated noise and with ``adapt_noise`` (``pdpas replay --adapt-noise``)
  against the smoothed solution, and the gate's recoveries (``pdpas_jax.app._innovations``);
  rows only, no targets.

The log's licence (BSD 3-clause, Lorenz Meier; ``../shared/data/px4-log376/LICENSE``) travels
with the results (``data_licence``).

Run: ``python experiments/realtime_flights.py [--ardupilot LOG.bin ...]``; writes
``experiments/results/realtime_flights.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import (  # noqa: E402
    RealtimeEstimator,
    StepLog,
    main,
    process_drop,
    replay,
    replay_errors,
    replay_inputs,
)

sys.path.insert(0, str(Path(__file__).parent))
from _common import SHARED, target, write_results  # noqa: E402

LOG = SHARED / "px4-log376"
NAVEGO = SHARED / "navego-synthetic"
NAVEGO_S = 300.0
LAG_S = 0.25


def _rows(outs):
    return jax.tree.map(lambda *xs: np.concatenate(xs), *(o.rows for o in outs))


def _against_smoothed(drop, runs: dict, latency: float = 0.0) -> dict:
    """Each replay of ``runs`` (``{name: RealtimeEstimator.from_drop keywords}``) against the
    smoothed solution of ``pdpas process`` (best method, the fixes at ``latency`` on both
    sides): fixes taken and rejected, horizontal RMS and maximum, the share of samples within
    3 sigma, the recoveries of the gate (``_innovations``)."""
    res = process_drop(drop, ("best",), progress=None, log=StepLog(None), gps_latency_s=latency)
    ref = res.frames["best"]
    ref_t = ref["t"].to_numpy() - drop.epoch
    out = {}
    for name, kw in runs.items():
        est = RealtimeEstimator.from_drop(drop, chunk_s=1.0, fix_delay_s=latency, **kw)
        imu, fixes = replay_inputs(drop, est)
        outs = replay(est, imu, fixes)
        rows = _rows(outs)
        r = np.asarray(pj.geodetic_to_ned(rows.nav.lat_rad, rows.nav.lon_rad, rows.nav.h_m,
                                          est.origin))  # fmt: skip
        s = np.stack([np.interp(rows.nav.t, ref_t, ref[c].to_numpy()) for c in "ned"], axis=1)
        e = r - s
        h = np.hypot(e[:, 0], e[:, 1])
        within = np.mean(np.abs(e[:, :2]) <= 3.0 * rows.sigma[:, :2])
        rejected = rows.updates.rejected
        out[name] = {
            "fixes": int(len(fixes.t)),
            "taken": int(sum(o.fixes_applied for o in outs)),
            "rejected": int(sum(o.fixes_rejected for o in outs)),
            "rejected_position": int(rejected[:, 0].sum()),
            "rejected_velocity": int(rejected[:, 1].sum()),
            "horiz_rms_vs_smoothed_m": float(np.sqrt(np.mean(h**2))),
            "horiz_max_vs_smoothed_m": float(h.max()),
            "within_3sigma": float(within),
            "recoveries_t": [round(x, 2) for x in est.recoveries],
            "noise_sigma_factor_end": (
                None if est.noise_adapter is None else est.noise_adapter.sigma_factor().tolist()
            ),
            "process_noise_scale_end": (
                None if est.noise_adapter is None else est.noise_adapter.q_scale
            ),
            "heading_known_after_s": float(est.ready_t - est.filter_args[0].t),
        }
        print(f"  {name.replace('_', ' ')}: {out[name]}", flush=True)
    return out


def px4() -> dict:
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        folder = Path(tmp) / "px4-log376"
        if main(["import", "px4", str(LOG), "--out", str(folder)]):
            raise RuntimeError("pdpas import px4 failed")
        drop = pj.load_drop(folder, allow_gaps=True)
    drop, gaps = pj.bridge_gaps(drop)
    print("PX4 log 376:", flush=True)
    out = {"dropouts_bridged": [round(g.length_s, 3) for g in gaps if not g.small]}
    out.update(_against_smoothed(drop, {"grown": dict(gaps=gaps), "not_grown": dict(gaps=())}))
    return out


def ardupilot(logs: list[Path]) -> dict:
    """ArduPilot DataFlash logs given on the command line (none ship with the repo or
    ``../shared``; e.g. the ArduCopter 3.1 logs of github.com/joeydouglas/dataflash_logs):
    the replay with the stated receiver noise and with ``adapt_noise``."""
    out = {}
    for log in logs:
        with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            folder = Path(tmp) / "log"
            if main(["import", "ardupilot", str(log), "--out", str(folder)]):
                raise RuntimeError(f"pdpas import ardupilot {log} failed")
            drop = pj.load_drop(folder, allow_gaps=True)
            drop, gaps = pj.bridge_gaps(drop)
            print(f"{log.name}:", flush=True)
            runs = {
                "stated_noise": dict(gaps=gaps),
                "adapted_noise": dict(gaps=gaps, adapt_noise=True),
            }
            out[log.name] = _against_smoothed(drop, runs)
    return out


def navego() -> dict:
    drop = pj.import_navego(NAVEGO, imu="imu1")
    t0 = float(drop.imu["t"].iloc[0])
    keep = {k: getattr(drop, k)[getattr(drop, k)["t"] <= t0 + NAVEGO_S].reset_index(drop=True)
            for k in ("imu", "gps")}  # fmt: skip
    drop = dataclasses.replace(drop, **keep)
    late = dataclasses.replace(drop, gps=drop.gps.assign(t=drop.gps["t"] + LAG_S))
    out = {}
    for name, d, delay in (("true_stamps", drop, 0.0), ("late_stamps", late, 0.0),
                           ("late_stated", late, LAG_S)):  # fmt: skip
        est = RealtimeEstimator.from_drop(d, chunk_s=1.0, fix_delay_s=delay)
        imu, fixes = replay_inputs(d, est)
        outs = replay(est, imu, fixes)
        tt = d.truth["t"].to_numpy()
        e = [o.r_t[:2] - [np.interp(float(o.state.t), tt, d.truth[c].to_numpy()) for c in "ne"]
             for o in outs]  # fmt: skip
        out[name] = {
            "fixes_delay_s": delay,
            "rows_horiz_rms_m": float(replay_errors(est, outs, d.truth)["gps"]["horiz_rms_m"]),
            "output_horiz_rms_m": float(np.sqrt(np.mean(np.sum(np.square(e), axis=1)))),
            "taken": int(sum(o.fixes_applied for o in outs)),
            "rejected": int(sum(o.fixes_rejected for o in outs)),
            "late": int(est.late_fixes),
        }
        print(f"  NaveGo imu1 {NAVEGO_S:g} s, {name.replace('_', ' ')}: {out[name]}", flush=True)
    return out


def data_licence() -> dict:
    return {
        "source": "PX4 flight log 376 (../shared/data/px4-log376)",
        "licence": "BSD 3-clause",
        "notice": (LOG / "LICENSE").read_text(),
    }


def run() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--ardupilot",
        nargs="*",
        type=Path,
        default=[],
        metavar="LOG.bin",
        help="ArduPilot DataFlash logs to replay as well (rows, no targets)",
    )
    args = ap.parse_args()
    p, n = px4(), navego()
    a = ardupilot(args.ardupilot)
    g, ng = p["grown"], p["not_grown"]
    true, late, stated = n["true_stamps"], n["late_stamps"], n["late_stated"]
    targets = [
        target("PX4 log 376: fixes taken", 100.0 * g["taken"] / g["fixes"], 99.0, "%", False),
        target(
            "PX4 log 376: horizontal RMS from the smoothed solution",
            g["horiz_rms_vs_smoothed_m"],
            0.5,
            "m",
            True,
        ),  # fmt: skip
        target(
            "PX4 log 376: samples within 3 sigma of the smoothed solution",
            100.0 * g["within_3sigma"],
            95.0,
            "%",
            False,
        ),  # fmt: skip
        target(
            "PX4 log 376 without the growth over dropouts: fixes rejected (the growth matters)",
            float(ng["rejected"]),
            50.0,
            "fixes",
            False,
        ),  # fmt: skip
        target(
            "NaveGo, fixes 0.25 s late, latency stated: RMS over the true stamps'",
            stated["rows_horiz_rms_m"] / true["rows_horiz_rms_m"],
            1.1,
            "x",
            True,
        ),  # fmt: skip
        target(
            "NaveGo, latency stated: the predicted output's RMS over the true stamps'",
            stated["output_horiz_rms_m"] / true["output_horiz_rms_m"],
            1.1,
            "x",
            True,
        ),  # fmt: skip
        target(
            "NaveGo, fixes 0.25 s late, not stated: RMS over the true stamps' (shows it)",
            late["rows_horiz_rms_m"] / true["rows_horiz_rms_m"],
            3.0,
            "x",
            False,
        ),  # fmt: skip
    ]
    write_results(
        __file__, targets, px4_log376=p, navego=n, ardupilot=a, data_licence=data_licence()
    )


if __name__ == "__main__":
    run()
