"""Range outputs against simulated truth over a Monte Carlo set of short tactical drops.

Each drop (``pdpas_jax.simulate_drop``, short mission, tactical IMU, all over one drop zone so
that the campaign has one target, the DZ impact point) is processed with the best method
(``pdpas_jax.app.process_drop``). From the solution, the IMU and the detected events:

* the impact point (`pdpas_jax.app._impact.impact_point`) against the truth table at the true
  impact time: horizontal error, and the miss distance from the target against the true miss;
* the parachute performance (`pdpas_jax.app._performance.parachute_performance`): opening peak
  g against the simulator's peak (``truth["opening_peak_g"]``, the payload's unfiltered peak
  specific force) and the steady descent rate against the truth's mean ``vd`` over the true
  steady span (full open to 1 s before impact);
* the campaign's CEP and R95 about the target (`impact_statistics`) from the estimated impact
  points against the same from the true impact points.

Run: ``python experiments/range_outputs.py [--drops 20] [--quick] [--scenario cds]``
(default: 20 drops, ~3-6 min on 2 shared cores; ``--quick``: 6 drops).
Writes ``experiments/results/range_outputs.json`` and prints the tables.
"""

import argparse
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from pyproj import Geod  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import (  # noqa: E402
    StepLog,
    Target,
    impact_point,
    impact_statistics,
    parachute_performance,
    process_drop,
)

sys.path.insert(0, str(Path(__file__).parent))
from _common import print_table, target, write_results  # noqa: E402

GEOD = Geod(ellps="WGS84")
DZ = (32.84, -114.39, 65.0)  # the drop zone's impact point: origin and target of every drop


RECEIVER = "modern"  # the simulator's GPS receiver model (pdpas_jax.GpsModel.modern)


def one_drop(scenario: str, seed: int, tgt: Target) -> dict:
    sim = pj.simulate_drop(
        scenario, "tactical", seed=seed, duration="short", origin=DZ, receiver=RECEIVER
    )
    drop, truth = sim.drop, sim.truth
    result = process_drop(drop, ("best",), progress=None, log=StepLog(None))
    traj = result.frames["best"].copy()
    traj["t"] = traj["t"] - drop.epoch
    ev = result.events
    row = {"seed": seed, "impact_detected": ev.impact is not None}
    est = impact_point(traj, ev.impact, tgt) if ev.impact is not None else None
    true = impact_point(drop.truth, truth["t_impact"], tgt)
    row.update(
        true_lat=true["lat_deg"], true_lon=true["lon_deg"], true_miss_m=true["miss_distance_m"]
    )
    if est is None:
        row.update(impact_err_m=np.nan, miss_err_m=np.nan, est_lat=np.nan, est_lon=np.nan)
    else:
        _, _, d = GEOD.inv(est["lon_deg"], est["lat_deg"], true["lon_deg"], true["lat_deg"])
        row.update(
            impact_err_m=float(d),
            miss_err_m=abs(est["miss_distance_m"] - true["miss_distance_m"]),
            est_lat=est["lat_deg"],
            est_lon=est["lon_deg"],
            impact_dt_s=ev.impact - truth["t_impact"],
        )
    perf = parachute_performance(traj, drop, ev)
    T = drop.truth
    span = (T.t >= truth["t_full_open"]) & (T.t <= truth["t_impact"] - 1.0)
    vd_true = float(T.vd[span].mean())
    peak = perf["opening_peak_g"]
    rate = perf["steady_descent_rate_m_s"]
    row.update(
        peak_g=peak,
        true_peak_g=truth["opening_peak_g"],
        peak_rel_err=np.nan if peak is None else abs(peak / truth["opening_peak_g"] - 1.0),
        descent_m_s=rate,
        true_descent_m_s=vd_true,
        descent_err_m_s=np.nan if rate is None else abs(rate - vd_true),
        inflation_s=perf["inflation_time_s"],
        true_fill_s=truth["fill_time_s"],
        oscillation_deg=perf["oscillation_amplitude_deg"],
        sea_level_m_s=perf["steady_descent_rate_sea_level_m_s"],
    )
    return row


def _max(rows, key):
    v = np.array([r[key] for r in rows], dtype=float)
    return float(np.nanmax(v)) if np.isfinite(v).any() else float("nan"), int(np.isnan(v).sum())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drops", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="6 drops")
    ap.add_argument("--scenario", default="cds", choices=("cds", "personnel", "guided"))
    args = ap.parse_args(argv)
    n = 6 if args.quick else args.drops
    tgt = Target(DZ[0], DZ[1], DZ[2], (25.0, 50.0, 100.0))
    rows = []
    t0 = time.perf_counter()
    for seed in range(n):
        rows.append(one_drop(args.scenario, seed, tgt))
        r = rows[-1]
        print(
            f"drop {seed + 1}/{n}: impact err {r['impact_err_m']:.2f} m, peak g "
            f"{r['peak_g']:.2f} (true {r['true_peak_g']:.2f}), descent {r['descent_m_s']:.2f} "
            f"(true {r['true_descent_m_s']:.2f}) m/s  [{time.perf_counter() - t0:.0f} s]",
            flush=True,
        )
    print()
    print_table(
        rows,
        [
            "seed",
            "impact_err_m",
            "miss_err_m",
            "true_miss_m",
            "peak_g",
            "true_peak_g",
            "descent_m_s",
            "true_descent_m_s",
            "inflation_s",
            "true_fill_s",
            "oscillation_deg",
        ],
    )
    ok = [r for r in rows if np.isfinite(r["impact_err_m"])]
    est = impact_statistics([r["est_lat"] for r in ok], [r["est_lon"] for r in ok], tgt)
    tru = impact_statistics([r["true_lat"] for r in ok], [r["true_lon"] for r in ok], tgt)
    cep_rel = abs(est["cep_m"] / tru["cep_m"] - 1.0)
    r95_rel = abs(est["r95_m"] / tru["r95_m"] - 1.0)
    imp_max, imp_missing = _max(rows, "impact_err_m")
    miss_max, _ = _max(rows, "miss_err_m")
    peak_max, peak_missing = _max(rows, "peak_rel_err")
    rate_max, rate_missing = _max(rows, "descent_err_m_s")
    imp = np.array([r["impact_err_m"] for r in rows], dtype=float)
    targets = [
        target("impact point error vs truth, max over drops", imp_max, 2.0, "m", True),
        target(
            "impact point error, drops within 2 m",
            float(np.mean(imp <= 2.0)),
            1.0,
            "fraction",
            False,
        ),
        target("miss distance error vs truth, max", miss_max, 2.0, "m", True),
        target("opening peak g relative error vs simulated peak, max", peak_max, 0.15, "", True),
        target("steady descent rate error vs truth mean, max", rate_max, 0.3, "m/s", True),
        target(f"campaign CEP ({len(ok)} drops) vs truth CEP, relative", cep_rel, 0.05, "", True),
        target("campaign R95 vs truth R95, relative", r95_rel, 0.05, "", True),
        target(
            "drops without a detected impact / opening / steady descent",
            float(imp_missing + peak_missing + rate_missing),
            0.0,
            "count",
            True,
        ),
    ]
    extra = {
        "scenario": args.scenario,
        "imu": "tactical",
        "receiver": RECEIVER,
        "drops": n,
        "wall_s": time.perf_counter() - t0,
        "impact_err_m": {
            "median": float(np.nanmedian(imp)),
            "p90": float(np.nanpercentile(imp, 90)),
        },
        "campaign_estimated": {
            k: est[k]
            for k in (
                "cep_m",
                "r95_m",
                "mean_point_of_impact",
                "dispersion_ellipse",
                "cep_estimator",
            )
        },
        "campaign_truth": {
            k: tru[k] for k in ("cep_m", "r95_m", "mean_point_of_impact", "dispersion_ellipse")
        },
        "rows": rows,
    }
    print(
        f"\nCEP est {est['cep_m']:.2f} m vs true {tru['cep_m']:.2f} m; R95 est "
        f"{est['r95_m']:.2f} m vs true {tru['r95_m']:.2f} m"
    )
    write_results(__file__, targets, **extra)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
