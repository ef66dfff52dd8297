"""Levenberg-Marquardt against optax L-BFGS on the joint fit (calibration._lbfgs).

The same problem (a short CDS drop released from 600 m, tactical IMU, 200 Hz, first motion to
the end: initial conditions, bias splines every 10 s on six channels, lever arm, station
offset, GPS position offset, optionally scale factors, and scale factors with misalignments:
the fit method's problem) solved by the library's LM (curvature
from the INS error model) and by preconditioned L-BFGS with the zoom line search (exact
reverse-mode gradients). Reported: cold and warm wall time, final cost, iterations and
function evaluations, and L-BFGS's time to reach the LM's final cost plus one (chi-square
within 2 of the LM solution: statistically the same fit), estimated as its warm time per
iteration times the first iteration at that cost.

Run: ``python experiments/bench_solvers.py [--repeats 3]``; writes
``experiments/results/bench_solvers.json``.
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import calibration as cal  # noqa: E402
import pdpas_jax as pj  # noqa: E402
from calibration import LbfgsConfig, fit_joint_lbfgs  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import first_call_time, print_table, target, write_results  # noqa: E402
from bench_calibration import joint_full_drop  # noqa: E402


def warm(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-iterations", type=int, default=300)
    args = ap.parse_args()
    sim = pj.simulate_drop("cds", "tactical", seed=1, duration="short", drop_agl_m=600.0)
    problem = joint_full_drop(sim)
    rows, targets = [], []
    cases = (("no_scale", False, False), ("with_scale", True, False),
             ("scale_misalignment", True, True))  # fmt: skip
    for tag, scale, mis in cases:
        config = cal.JointConfig(fit_scale=scale, fit_misalignment=mis)
        lm = lambda c=config: cal.fit_joint(problem, c)
        cold_lm = first_call_time(lm)
        warm_lm = warm(lm, args.repeats)
        f_lm = lm()
        lb_cfg = LbfgsConfig(max_iterations=args.max_iterations)
        lb = lambda c=config, b=lb_cfg: fit_joint_lbfgs(problem, c, b)
        cold_lb = first_call_time(lb)
        warm_lb = warm(lb, args.repeats)
        f_lb = lb()
        c_lm, c_lb = float(f_lm.cost), float(f_lb.cost)
        hist = np.asarray(f_lb.cost_history)
        it_lb = int(f_lb.iterations)
        reach = np.flatnonzero(hist <= c_lm + 1.0)
        t_reach = (reach[0] * warm_lb / max(it_lb, 1)) if reach.size else float("nan")
        rows += [
            {"case": f"lm_{tag}", "params": int(f_lm.uncertainty.sigma.shape[0]),
             "cold_s": cold_lm, "warm_s": warm_lm, "cost": c_lm,
             "iterations": int(f_lm.iterations), "evaluations": int(f_lm.iterations) + 1},
            {"case": f"lbfgs_{tag}", "params": int(f_lb.x.shape[0]), "cold_s": cold_lb,
             "warm_s": warm_lb, "cost": c_lb, "iterations": it_lb,
             "evaluations": int(f_lb.evaluations), "grad_scaled": float(f_lb.grad_scaled),
             "time_to_lm_cost_s": t_reach,
             "iterations_to_lm_cost": int(reach[0]) if reach.size else None},
        ]  # fmt: skip
        targets.append(target(f"lbfgs_over_lm_final_cost_{tag}", c_lb / c_lm, 1.001, "x", True))
        targets.append(target(f"lbfgs_over_lm_warm_time_{tag}", warm_lb / warm_lm, 1.0, "x", True))
    print_table(rows, ["case", "params", "cold_s", "warm_s", "cost", "iterations", "evaluations"])
    write_results(__file__, targets, rows=rows, samples=int(problem.imu.t.shape[0]),
                  fixes=int(np.sum(np.asarray(problem.fixes.weight))))  # fmt: skip


if __name__ == "__main__":
    main()
