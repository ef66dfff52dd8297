"""``pdpas refit`` as a user runs it (issue 15): rapid Euler-IC re-fits over windows of the
canopy descent, in fresh processes, on simulated drops whose truth is known.

Drops: CDS, personnel and guided missions released from 600 m (about a minute of GPS under the
canopy), tactical and consumer IMUs, seeds outside the tests' and the studies'. Every drop is
written as a drop folder and re-fitted by ``pdpas refit DROP --window T0:T1 --every S --json``
twice, each time in a fresh process on the same compilation cache folder (empty, then as the
first process left it), from 8 s after GPS acquisition to 8 s before impact. Recorded per
process: the ``ms`` of every fit from the JSON (a fit's own wall time: its mechanization over
the window and the Gauss-Newton steps; the first fit of a process also loads or compiles the
program), the process's wall and CPU seconds, and the fitted angles at each window start
against the simulator's truth.

Targets: every fit after the first of its process <= 20 ms (the worst such fit over all
processes, and the median); yaw at the window start within 1 deg of truth (the worst fit, per
grade; and the worst of the fits that report yaw observable: a window without horizontal
acceleration cannot show yaw, and the fit says so with a large sigma); the yaw errors within 2
of their own sigma for about 95 % of the fits (an honest sigma). The machine is shared: its load
average is recorded with the numbers.

Each fit's sigma is the fit's own (GPS noise) combined with the propagated uncertainty of the
sensor corrections it applied (``sigma_rpy_fit_deg`` is the first alone; the coverage of both
is reported). The fits are chained (``pdpas refit``'s default: each window's prior is the fits
before it); the JSON records how many fits broke the chain (fitted again from the wide prior).

Run: ``python experiments/bench_refit.py`` (``--quick``: one drop per grade;
``--one-process``: one process per drop, not two). Writes
``experiments/results/bench_refit.json``.
"""

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import print_table, target, target_range, write_results  # noqa: E402
from bench_cli import pdpas_command  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ("cds", "personnel", "guided")
GRADES = ("tactical", "consumer")
FIRST_SEED = 4100
EVERY_S = 6.0
MARGIN_S = 8.0


def run_refit(folder: Path, window: tuple[float, float], cache: Path, out: Path) -> dict:
    """One fresh ``pdpas refit`` process; its JSON, wall and CPU seconds."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "PDPAS_CACHE_DIR": str(cache)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # an installed package has its bytecode
    args = [
        *pdpas_command(), "refit", str(folder), "--window", f"{window[0]}:{window[1]}",
        "--every", f"{EVERY_S:g}", "--json", str(out),
    ]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise RuntimeError(f"pdpas refit {folder} failed:\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"doc": json.loads(out.read_text()), "wall_s": wall, "cpu_s": cpu}


def angle_errors(sim, fits: list[dict]) -> np.ndarray:
    """(fits, 3) roll, pitch, yaw minus the truth at each window start, deg, wrapped."""
    tr = sim.drop.truth
    t = tr["t"].to_numpy() + sim.drop.epoch
    rpy = tr[["roll_deg", "pitch_deg", "yaw_deg"]].to_numpy()
    errs = []
    for f in fits:
        k = int(np.clip(np.searchsorted(t, f["t0"]), 0, len(t) - 1))
        errs.append((np.asarray(f["rpy_deg"]) - rpy[k] + 180.0) % 360.0 - 180.0)
    return np.asarray(errs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one drop (CDS) per grade")
    ap.add_argument(
        "--one-process", action="store_true",
        help="one process per drop (empty cache), not two: the same fits, half the time",
    )  # fmt: skip
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    from pdpas_jax import simulate_drop

    scenarios = SCENARIOS[:1] if args.quick else SCENARIOS
    load_start = os.getloadavg()
    rows, warm_ms, warm_cpu = [], [], []
    yaw_worst = {g: 0.0 for g in GRADES}
    yaw_z = {g: [] for g in GRADES}  # yaw error / its sigma, every fit
    yaw_obs = {g: [] for g in GRADES}  # |yaw error| of fits that report yaw observable
    yaw_z_fit = {g: [] for g in GRADES}  # yaw error / the fit's own sigma (without corrections)
    tilt_z = {g: [] for g in GRADES}  # roll, pitch errors / their sigma
    n_fits = {g: 0 for g in GRADES}
    with tempfile.TemporaryDirectory(prefix="bench-refit-") as tmp:
        root = Path(tmp)
        cache = root / "cache"
        for g, grade in enumerate(GRADES):
            for s, scenario in enumerate(scenarios):
                seed = FIRST_SEED + 10 * g + s
                sim = simulate_drop(scenario, grade, seed=seed, duration="short", drop_agl_m=600.0)
                folder = sim.write(root / f"{scenario}-{grade}-{seed}")
                ep = sim.drop.epoch
                window = (
                    ep + sim.truth["t_gps_reacquired"] + MARGIN_S,
                    ep + sim.truth["t_impact"] - MARGIN_S,
                )
                runs = ("empty cache",) if args.one_process else ("empty cache", "warm cache")
                for run in runs:
                    r = run_refit(folder, window, cache, root / "fits.json")
                    fits = [f for f in r["doc"]["fits"] if f["fitted"]]
                    ms = [f["ms"] for f in fits]
                    cpu = [f["cpu_ms"] for f in fits]
                    err = angle_errors(sim, fits)
                    later = ms[1:]
                    warm_ms.extend(later)
                    warm_cpu.extend(cpu[1:])
                    yaw_worst[grade] = max(yaw_worst[grade], float(np.max(np.abs(err[:, 2]))))
                    sig_y = np.array([f["sigma_rpy_deg"][2] for f in fits])
                    obs = np.array([bool(f["yaw_observable"]) for f in fits])
                    if run == runs[-1]:  # the same fits in every process: count once
                        yaw_z[grade].extend((err[:, 2] / sig_y).tolist())
                        sig_fit = np.array([f["sigma_rpy_fit_deg"][2] for f in fits])
                        yaw_z_fit[grade].extend((err[:, 2] / sig_fit).tolist())
                        sig_t = np.array([f["sigma_rpy_deg"][:2] for f in fits])
                        tilt_z[grade].extend((err[:, :2] / sig_t).ravel().tolist())
                        yaw_obs[grade].extend(np.abs(err[obs, 2]).tolist())
                        n_fits[grade] += len(fits)
                    rows.append({
                        "drop": f"{scenario} {grade} {seed}", "cache": run, "fits": len(fits),
                        "first_ms": ms[0],
                        "later_median_ms": statistics.median(later) if later else None,
                        "later_max_ms": max(later) if later else None,
                        "later_median_cpu_ms": statistics.median(cpu[1:]) if later else None,
                        "yaw_max_deg": float(np.max(np.abs(err[:, 2]))),
                        "tilt_max_deg": float(np.max(np.abs(err[:, :2]))),
                        "yaw_observable": f"{int(obs.sum())}/{len(fits)}",
                        "chain_broken": sum(bool(f.get("chain_broken")) for f in fits),
                        "yaw_within_2sigma": float(np.mean(np.abs(err[:, 2]) <= 2 * sig_y)),
                        "yaw_sigma_median_deg": float(np.median(sig_y)),
                        "yaw_sigma_fit_median_deg": float(
                            np.median([f["sigma_rpy_fit_deg"][2] for f in fits])
                        ),
                        "reduced_chi2_median": float(
                            np.median([f["reduced_chi2"] for f in fits])
                        ),
                        "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
                    })  # fmt: skip
                    print_table(rows[-1:], list(rows[-1]))
    print()
    print_table(rows, list(rows[0]))
    targets = [
        target("refit: every fit after the first of its process (worst)", max(warm_ms), 20,
               "ms", True),
        target("refit: fits after the first (median)", statistics.median(warm_ms), 20, "ms",
               True),
        target("refit: fits after the first, CPU time all threads (median)",
               statistics.median(warm_cpu), 20, "ms", True),
    ]  # fmt: skip
    for grade in GRADES:
        targets.append(
            target(f"refit {grade}: yaw at the window start vs truth (worst fit)",
                   yaw_worst[grade], 1.0, "deg", True)
        )  # fmt: skip
        if yaw_obs[grade]:
            targets.append(
                target(f"refit {grade}: yaw vs truth, worst of the {len(yaw_obs[grade])} fits "
                       f"reporting yaw observable (of {n_fits[grade]})",
                       max(yaw_obs[grade]), 1.0, "deg", True)
            )  # fmt: skip
        # the first the target; then, for information, the fit's own sigma alone (before the
        # corrections' uncertainty was propagated) and the tilt's sigma
        for what, zs in (
            ("yaw errors within 2 of their sigma (honest: ~95 %)", yaw_z),
            ("yaw errors within 2 of the fit's own sigma (without the corrections' "
             "uncertainty; the old sigma)", yaw_z_fit),
            ("roll, pitch errors within 2 of their sigma", tilt_z),
        ):  # fmt: skip
            z = np.abs(np.asarray(zs[grade]))
            name = f"refit {grade}: {what}"
            targets.append(target_range(name, 100.0 * float(np.mean(z <= 2.0)), 80.0, 99.5, "%"))
    write_results(
        __file__, targets, rows=rows, every_s=EVERY_S, margin_s=MARGIN_S,
        load_average_at_start=load_start, load_average_at_end=os.getloadavg(),
        processes_per_drop=1 if args.one_process else 2,
    )  # fmt: skip


if __name__ == "__main__":
    main()
