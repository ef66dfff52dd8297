"""Filter + smoother cost per IMU sample on one core: the IMU-rate 15-state filter
(``ekf_filter`` + ``rts_smooth``, the reference, in the same process) against the multi-rate
filter (``_estimation/multirate.py``) at several decimations, 15 and 27 states, on one
simulated short CDS drop (tactical IMU, 200 Hz). Also the multi-rate 15-state solution's
largest difference from the reference (position, m; sigma, relative), which chooses the rate.

Run: ``python experiments/bench_filter.py [--repeats 5]``. One core: the process pins itself
(``os.sched_setaffinity``, before JAX starts its threads) to the first CPU it may use, and
Eigen runs single-threaded (``--xla_cpu_multi_thread_eigen=false``). The XLA flags alone do
not make it one core: XLA:CPU's thunk executor hands a loop body's independent kernels to
other threads, so an unpinned process measured more CPU than wall time. Times are the median
CPU seconds of a call (pinned, so the time on one core) next to its wall time, with the load
average at the start and the end.

Also measured (15 states): where the time goes (the filter alone and the smoother alone at
20 and 10 Hz, split into per-IMU-step and per-epoch costs, :func:`_breakdown`), and the
filter + smoother of 8 drops vectorised together (``jax.vmap``), per drop: what a campaign
with ``lanes=8`` would cost.
Writes ``experiments/results/bench_filter.json``.
"""

import os

_CPU = min(os.sched_getaffinity(0))
os.sched_setaffinity(0, {_CPU})  # one core for this process and every thread it starts
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
).strip()

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax import SensorPrior, extended_initial_covariance, mr_filter, mr_smooth  # noqa: E402
from pdpas_jax.app import StepLog, best_inputs, prepare_drop  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _common import print_table, target, write_results  # noqa: E402


def _median_time(fn, args, repeats):
    """Median CPU seconds of this process per call (XLA pinned to one thread: the time on one
    core, which a loaded shared machine inflates far less than the wall time) and median wall
    seconds, after a compiling call."""
    jax.block_until_ready(fn(*args))  # compile
    cpu, wall = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return float(np.median(cpu)), float(np.median(wall))


def _breakdown(forward, cov0, n_samples: int, repeats: int) -> dict:
    """CPU us per IMU sample of the parts of the 15-state filter and smoother. The filter
    alone and the smoother alone at 20 and 10 Hz; a part's cost ``a + b / K`` per sample
    splits into its per-IMU-step part ``a`` (the nominal mechanization, the inputs of ``F``;
    the smoother's per-sample interpolation and injection) and its per-epoch part ``b / K``
    (covariance steps, fixes; the smoother's backward recursion)."""
    us = lambda t: t / n_samples * 1e6  # noqa: E731
    smooth = {K: jax.jit(lambda f, K=K: mr_smooth(f._replace(decimation=K))) for K in (10, 20)}
    out = {}
    for K in (10, 20):
        fwd = jax.jit(lambda c, K=K: forward(c, K))
        f = fwd(cov0)
        out[K] = (
            us(_median_time(fwd, (cov0,), repeats)[0]),
            us(_median_time(smooth[K], (f,), repeats)[0]),
        )
    (f10, s10), (f20, s20) = out[10], out[20]

    @jax.jit
    def lanes8(covs):
        return jax.vmap(lambda c: mr_smooth(forward(c, 10)).sigma)(covs)

    t_v, _ = _median_time(lanes8, (jnp.stack([cov0] * 8),), repeats)
    return {
        "filter_us_per_sample_20hz": f10,
        "filter_us_per_sample_10hz": f20,
        "filter_per_imu_step_us": 2 * f20 - f10,
        "filter_per_epoch_us": 20 * (f10 - f20),
        "smoother_us_per_sample_20hz": s10,
        "smoother_us_per_sample_10hz": s20,
        "smoother_per_sample_us": 2 * s20 - s10,
        "smoother_per_epoch_us": 20 * (s10 - s20),
        "vmapped_8_drops_20hz_us_per_sample_per_drop": us(t_v) / 8,
        "host_side": "none: filter and smoother are one compiled call per drop",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    args_cli = ap.parse_args()
    sim = pj.simulate_drop("cds", "tactical", seed=1000, duration="short")
    prep = prepare_drop(sim.drop, StepLog(None))
    inp = best_inputs(sim.drop, prep.imu, prep.ic, prep.errors, prep.bias_sigma, prep.events)
    cov15 = inp.cov0[:15, :15]
    cov27 = extended_initial_covariance(cov15, SensorPrior.from_datasheet_class(5.1, 0.1), 27)
    n_samples = int(inp.imu.t.shape[0])

    @jax.jit
    def reference(cov0):
        f = pj.ekf_filter(
            inp.initial, cov0, inp.imu, inp.fixes, inp.noise, inp.lever, errors=inp.errors
        )
        return f, pj.rts_smooth(f)

    def forward(cov0, K):
        return mr_filter(
            inp.initial,
            cov0,
            inp.imu,
            inp.fixes,
            inp.noise,
            inp.lever,
            errors=inp.errors,
            decimation=K,
        )

    def multirate(K):
        @jax.jit
        def run(cov0):
            f = forward(cov0, K)
            return f, mr_smooth(f)

        return run

    load_start = os.getloadavg()
    t_ref, wall_ref = _median_time(reference, (cov15,), args_cli.repeats)
    _, s_ref = reference(cov15)
    n = inp.n
    o = (float(s_ref.nav.lat_rad[0]), float(s_ref.nav.lon_rad[0]), float(s_ref.nav.h_m[0]))

    def ned(nav):
        return np.asarray(pj.geodetic_to_ned(nav.lat_rad[:n], nav.lon_rad[:n], nav.h_m[:n], o))

    rows = [
        {
            "filter": "IMU rate, 15 states (reference)",
            "decimation": 1,
            "us_per_sample": t_ref / n_samples * 1e6,
            "us_per_sample_wall": wall_ref / n_samples * 1e6,
            "pos_diff_m": 0.0,
            "sigma_rel_max": 0.0,
        }
    ]
    for K in (10, 20):
        fn = multirate(K)
        for name, cov in (("15 states", cov15), ("27 states", cov27)):
            t, wall = _median_time(fn, (cov,), args_cli.repeats)
            row = {
                "filter": f"multi-rate, {name}",
                "decimation": K,
                "us_per_sample": t / n_samples * 1e6,
                "us_per_sample_wall": wall / n_samples * 1e6,
            }
            if name == "15 states":
                _, s = fn(cov)
                row["pos_diff_m"] = float(np.abs(ned(s.nav) - ned(s_ref.nav)).max())
                ratio = np.asarray(s.sigma[:n]) / np.asarray(s_ref.sigma[:n])
                row["sigma_rel_max"] = float(np.abs(ratio - 1).max())
            rows.append(row)
            print(row, flush=True)
    print_table(rows, list(rows[0].keys()))
    breakdown = _breakdown(forward, cov15, n_samples, args_cli.repeats)
    print(breakdown, flush=True)
    best = next(r for r in rows if r["filter"] == "multi-rate, 27 states" and r["decimation"] == 10)
    best15 = next(
        r for r in rows if r["filter"] == "multi-rate, 15 states" and r["decimation"] == 10
    )
    targets = [
        target(
            "filter+smoother, multi-rate 27 states at 20 Hz (CPU, one thread)",
            best["us_per_sample"],
            2.0,
            "us/sample",
            True,
        ),
        target(
            "filter+smoother, multi-rate 15 states at 20 Hz (CPU, one thread)",
            best15["us_per_sample"],
            2.0,
            "us/sample",
            True,
        ),
        target("multi-rate 15 states vs IMU rate: position", best15["pos_diff_m"], 0.01, "m", True),
        target("multi-rate 15 states vs IMU rate: sigma", best15["sigma_rel_max"], 0.01, "x", True),
    ]
    write_results(
        __file__,
        targets,
        rows=rows,
        breakdown_15_states_20_hz=breakdown,
        pinned_cpu=_CPU,
        samples=n_samples,
        reference_us_per_sample=t_ref / n_samples * 1e6,
        repeats=args_cli.repeats,
        timing_note="us_per_sample: median CPU seconds per call / samples, the process pinned "
        "to one core; us_per_sample_wall: the median wall time, inflated by other jobs on the "
        "machine (2 cores shared by several sessions)",
        load_average_start_end=[load_start, os.getloadavg()],
    )


if __name__ == "__main__":
    main()
