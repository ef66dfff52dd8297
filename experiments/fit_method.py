"""The fit method (``pdpas process --method fit``) against the best method on every IMU preset.

One simulated short CDS drop per preset (and per seed); both methods on it as ``pdpas process
--compare`` runs them; the pre-GPS (exit to GPS acquisition) horizontal and vertical position
RMS against truth, and the fit's warm time (the compiled joint fit alone, second run of the
drop: the first compiles). Targets (issue 15): the fit within 1.5x the best method's pre-GPS
error on every preset (median over the seeds, horizontal and vertical), the whole-drop fit
<= 2 s warm. Each row also has the largest distance between the fit's forward run and its
backward run from the fitted state at GPS acquisition (``forward_backward_max_m``).

Run: ``python experiments/fit_method.py [--presets ideal tactical consumer paper] [--seeds 2]``;
writes ``experiments/results/fit_method.json``.
"""

import argparse
import resource
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import process_drop  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import print_table, target, write_results  # noqa: E402


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--presets", nargs="+", default=["ideal", "tactical", "consumer", "paper"])
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args()
    rows = []
    for preset in args.presets:
        for seed in range(args.seeds):
            sim = pj.simulate_drop("cds", preset, seed=200 + seed, duration="short")
            process_drop(sim.drop, ("fit",), progress=None)  # compiles (first of the shape)
            t0, c0 = time.perf_counter(), _cpu()
            alone = process_drop(sim.drop, ("fit",), progress=None)
            fit_alone = time.perf_counter() - t0, _cpu() - c0
            t0, c0 = time.perf_counter(), _cpu()
            res = process_drop(sim.drop, ("best", "fit"), progress=None)
            wall, cpu = time.perf_counter() - t0, _cpu() - c0
            row = {"preset": preset, "seed": 200 + seed, "process_both_s": wall,
                   "process_both_cpu_s": cpu}  # fmt: skip
            for m in ("best", "fit"):
                ph = res.errors[m]["truth"]["phases"]["exit_to_gps"]
                row[f"{m}_h_m"] = ph["pos_horiz_m"]["rms"]
                row[f"{m}_v_m"] = ph["pos_vert_m"]["rms"]
            d = res.solutions["fit"].diagnostics
            row.update(fit_s=d["fit_seconds"], converged=d["converged"],
                       iterations=d["iterations"],
                       forward_backward_max_m=d.get("forward_backward_max_m"),
                       fit_alone_s=alone.solutions["fit"].diagnostics["fit_seconds"],
                       fit_alone_cpu_s=alone.solutions["fit"].diagnostics["fit_cpu_seconds"],
                       process_fit_s=fit_alone[0], process_fit_cpu_s=fit_alone[1])  # fmt: skip
            rows.append(row)
            print(row)
    print_table(rows, ["preset", "seed", "best_h_m", "fit_h_m", "best_v_m", "fit_v_m",
                       "fit_alone_s", "fit_alone_cpu_s", "converged", "iterations"])  # fmt: skip
    targets = []
    for preset in args.presets:
        sel = [r for r in rows if r["preset"] == preset]
        for c in ("h", "v"):
            ratio = float(np.median([r[f"fit_{c}_m"] / r[f"best_{c}_m"] for r in sel]))
            targets.append(target(f"{preset}_fit_over_best_pre_gps_{c}", ratio, 1.5, "x", True))
    targets.append(
        target("fit_whole_drop_warm_s_median", float(np.median([r["fit_alone_s"] for r in rows])),
               2.0, "s", True)
    )
    # beside the wall-time target: the same fits' CPU seconds (the machine may be shared)
    cpu_median = float(np.median([r["fit_alone_cpu_s"] for r in rows]))
    write_results(__file__, targets, rows=rows, fit_whole_drop_warm_cpu_s_median=cpu_median)


if __name__ == "__main__":
    main()
