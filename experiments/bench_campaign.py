"""Campaign benchmark (issue 6, part 4): many drops as one batch versus one by one, and the
streaming latency of the operational estimator.

Campaign: guided-parafoil drops released from 2,650 m above the drop zone (``simulate_drop``
with ``drop_agl_m``; tactical IMU at 200 Hz, 5 Hz GPS), so that the span the best method
processes (from 1 s before first motion to the end of the record) is about 10 minutes,
~120,000 IMU samples per drop. The drops are simulated once into
``experiments/.cache/campaign-10min/`` (Parquet folders, not in git) and loaded from there.

* one by one: ``process_drop(drop, ("best",))`` for each drop in turn, in this process (the
  first call compiles);
* as one batch: ``process_campaign(drops[:n])`` for n = 1, 8, 32, 100: host steps per drop,
  the filter and smoother for all n in one compiled call sharded over one JAX CPU device per
  core (this script asks for them before JAX starts), then the tables and error analysis.
  Each n is run twice (the first run compiles that batch shape, the second is warm), except
  100: its results alone take ~12 GB of the 24 GB machine, so it runs once, compiling.

Both paths produce the same solution (checked here on the first drop). Writing the per-drop
outputs (figures, CSV, report) is timed separately on a few drops: it is not part of the
estimator and runs after it.

Streaming: a simulated CDS drop (tactical IMU, 200 Hz, 5 Hz GPS, a jamming outage) is replayed
through :class:`RealtimeEstimator` in 1 s chunks (200 samples, 12 fix slots) as fast as
possible, ``REPEATS`` times with fresh estimators; every chunk's wall time (host padding, the
compiled ``filter_step``, the copy back) is recorded. Reported: the first (compiling) chunk,
then the median, p95 and max over all later chunks, the median of the per-replay medians, the
compiled step alone (``median_time`` on one chunk, no host work), and the number of
compilations.

Short-drop campaign with full outputs: ``SHORT_DROPS`` short CDS drops (tactical IMU, 200 Hz)
through ``process_campaign`` and then ``write_outputs`` for each (figures, tables, report),
seconds of processed data per wall second.

Targets (issue 14): 100 drops of 10 min at 200 Hz in <= 60 s (the batch, minimal outputs:
the campaign's results in memory); <= 4 minutes with full outputs (the batch plus 100 times
the measured per-drop write time: projected, since writing 100 drops' outputs here would
take longer than the batch); peak memory (this process's maximum resident set) <= 8 GB; the
short-drop campaign with full outputs >= 100x real time; one second of 200 Hz data through
the streaming estimator in < 20 ms (>= 50x real time), compiled once.

    .venv/bin/python experiments/bench_campaign.py [--drops 100] [--loop-drops 100]

``--drops 0`` runs the streaming and short-drop parts only and lists the ten-minute
campaign's targets as not run (value null, not met).

Writes ``experiments/results/bench_campaign.json`` and ``bench_campaign.png``.
"""

import argparse
import gc
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from pdpas_jax.app import request_cpu_devices  # noqa: E402

request_cpu_devices()  # before JAX starts its backends

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from _common import RESULTS, median_time, target, write_results  # noqa: E402

import pdpas_jax as pj  # noqa: E402
import pdpas_jax.app as rt  # noqa: E402
from pdpas_jax import load_drop  # noqa: E402
from pdpas_jax.app import StepLog, process_campaign, process_drop, write_outputs  # noqa: E402

REPEATS = 5
CHUNK_S = 1.0
CACHE = Path(__file__).resolve().parent / ".cache" / "campaign-10min"
DROP_AGL_M = 2650.0
BATCHES = (1, 8, 32, 100)
TARGET_S = 60.0
FULL_TARGET_S = 240.0
PEAK_TARGET_GB = 8.0
SHORT_DROPS = 6
SHORT_TARGET_X = 100.0


def campaign_drops(n: int) -> list:
    """The n benchmark drops, simulated into the cache on first use, loaded from it."""
    folders = campaign_folders(n)
    t0 = time.perf_counter()
    drops = [load_drop(f) for f in folders]
    print(f"loaded {n} drops in {time.perf_counter() - t0:.1f} s")
    return drops


def campaign_folders(n: int) -> list[Path]:
    """The n benchmark drops' folders, simulated into the cache where missing."""
    CACHE.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for seed in range(n):
        folder = CACHE / f"guided-short-{seed:04d}"
        if not (folder / "drop.toml").is_file():
            sim = pj.simulate_drop(
                "guided", "tactical", seed=seed, duration="short", drop_agl_m=DROP_AGL_M
            )
            sim.write(folder, format="parquet", overwrite=True)
            print(f"  simulated {folder.name} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return [CACHE / f"guided-short-{seed:04d}" for seed in range(n)]


def processed_samples(drop) -> int:
    t = drop.imu["t"].to_numpy()
    return int(np.sum(t >= drop.settings.first_motion - 1.0))


def campaign(drops: list, loop_drops: int) -> tuple[dict, list[dict]]:
    n_samples = [processed_samples(d) for d in drops]
    print(
        f"{len(drops)} drops, processed span {np.median(n_samples) / 200 / 60:.1f} min median "
        f"({min(n_samples)}-{max(n_samples)} samples), {len(jax.devices())} devices"
    )
    # One by one.
    loop = []
    for k, d in enumerate(drops[:loop_drops]):
        t0 = time.perf_counter()
        res = process_drop(d, ("best",), log=StepLog(None))
        loop.append(time.perf_counter() - t0)
        if k == 0:
            first_loop = res.frames["best"]
        print(f"  one by one: drop {k + 1:3d}/{loop_drops} {loop[-1]:6.2f} s", flush=True)
    rows = []
    del res
    for n in [b for b in BATCHES if b <= len(drops)]:
        runs = []
        # The largest batch runs once (its first run, with compilation, is the target's number):
        # the results of 100 ten-minute drops take ~12 GB, two runs do not fit in 24 GB.
        for rep in range(2 if n < max(BATCHES) else 1):
            res = None
            gc.collect()
            t0 = time.perf_counter()
            res = process_campaign(drops[:n], progress=None)
            runs.append(time.perf_counter() - t0)
            if res.failures:
                raise RuntimeError(f"campaign failures: {res.failures}")
            print(f"  batch of {n:3d} (run {rep + 1}): {runs[-1]:7.1f} s {res.timings}", flush=True)
        if n == 1:
            a = first_loop
            b = res.results[drops[0].settings.name].frames["best"]
            num = a.select_dtypes("number").columns
            same = float(np.nanmax(np.abs(a[num].to_numpy() - b[num].to_numpy())))
        loop_n = sum(loop[:n]) if n <= len(loop) else None
        rows.append(
            {
                "drops": n,
                "batch_first_s": runs[0],
                "batch_warm_s": runs[-1] if len(runs) > 1 else None,
                "batch_per_drop_s": runs[-1] / n,
                "one_by_one_s": loop_n,
                "one_by_one_projected_s": loop_n or statistics.median(loop[1:] or loop) * n,
                "speedup": (loop_n or statistics.median(loop[1:] or loop) * n) / runs[-1],
                "timings_warm": res.timings,
                "batches": res.batches,
            }
        )
    # Writing the per-drop outputs (figures, CSV, report) for a few drops.
    write_s = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, name in enumerate(list(res.results)[:3]):
            t0 = time.perf_counter()
            write_outputs(res.results[name], Path(tmp) / name, "best", StepLog(None))
            write_s.append(time.perf_counter() - t0)
            print(f"  outputs of drop {k + 1}: {write_s[-1]:.1f} s")
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    table = {
        "drops": len(drops),
        "devices": len(jax.devices()),
        "processed_samples_median": int(np.median(n_samples)),
        "one_by_one_per_drop_s": loop,
        "rows": rows,
        "batch_vs_loop_max_abs_difference": same,
        "write_outputs_per_drop_s": write_s,
        "peak_rss_gb": peak_gb,
    }
    targets = []
    by_n = {r["drops"]: r for r in rows}
    if 100 in by_n:
        r = by_n[100]
        targets.append(
            target(
                "100 drops of 10 min at 200 Hz as one batch",
                r["batch_first_s"],
                TARGET_S,
                "s",
                True,
            )
        )
        full = r["batch_first_s"] + 100 * statistics.median(write_s)
        table["full_outputs_100_projected_s"] = full
        targets.append(
            target(
                "100 drops of 10 min with full outputs (batch + 100 x measured write, projected)",
                full,
                FULL_TARGET_S,
                "s",
                True,
            )
        )
    targets.append(target("peak memory (max RSS)", peak_gb, PEAK_TARGET_GB, "GB", True))
    figure(rows, loop)
    return table, targets


def short_campaign() -> tuple[dict, list[dict]]:
    """``SHORT_DROPS`` short CDS drops: the campaign, then every drop's full outputs."""
    drops = [
        pj.simulate_drop("cds", "tactical", seed=300 + k, duration="short").drop
        for k in range(SHORT_DROPS)
    ]
    data_s = sum(processed_samples(d) for d in drops) / 200.0
    runs, cpu = [], []
    for _ in range(2):  # the first run compiles the batch shape; the second is what a user
        gc.collect()  # of a warm cache sees
        t0, c0 = time.perf_counter(), _cpu_s()
        res = process_campaign(drops, progress=None)
        t_batch = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            for name, r in res.results.items():
                write_outputs(r, Path(tmp) / name, "best", StepLog(None))
        runs.append((t_batch, time.perf_counter() - t0))
        cpu.append(_cpu_s() - c0)
        print(
            f"  short campaign: batch {t_batch:.1f} s, with outputs {runs[-1][1]:.1f} s "
            f"wall, {cpu[-1]:.1f} CPU s"
        )
    table = {
        "drops": SHORT_DROPS,
        "data_s": data_s,
        "runs_batch_and_total_s": runs,
        "runs_cpu_s": cpu,
        "load_average_end": list(os.getloadavg()),
        "realtime_factor_first": data_s / runs[0][1],
        "realtime_factor_warm": data_s / runs[1][1],
    }
    name = f"campaign of {SHORT_DROPS} short drops with full outputs, warm (data s per wall s)"
    return table, [target(name, table["realtime_factor_warm"], SHORT_TARGET_X, "x", False)]


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (output workers)."""
    own, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def not_run(reason: str) -> list[dict]:
    """The ten-minute campaign's targets, listed unmeasured (``--drops 0``)."""
    goals = (
        ("100 drops of 10 min at 200 Hz as one batch", f"<= {TARGET_S:g}", "s"),
        ("100 drops of 10 min with full outputs", f"<= {FULL_TARGET_S:g}", "s"),
        ("peak memory (max RSS) of the 100-drop campaign", f"<= {PEAK_TARGET_GB:g}", "GB"),
    )
    return [
        {"name": n, "value": None, "target": g, "unit": u, "met": False, "note": reason}
        for n, g, u in goals
    ]


def figure(rows: list[dict], loop: list[float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = np.array([r["drops"] for r in rows])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax.plot(n, [r["batch_first_s"] for r in rows], "o-", label="one batch, first run (compiles)")
    warm = [(r["drops"], r["batch_warm_s"]) for r in rows if r["batch_warm_s"] is not None]
    ax.plot(*zip(*warm, strict=True), "s-", label="one batch, warm")
    k = np.arange(1, len(loop) + 1)
    ax.plot(k, np.cumsum(loop), "-", color="0.4", label="one by one")
    ax.axhline(TARGET_S, color="r", ls=":", label=f"target {TARGET_S:g} s for 100")
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="drops",
        ylabel="wall time, s",
        title="10-min drops at 200 Hz, best method",
    )
    ax.legend(fontsize=8)
    ax2.plot(n, [r["batch_per_drop_s"] for r in rows], "s-", label="one batch (last run)")
    ax2.axhline(statistics.median(loop[1:] or loop), color="0.4", label="one by one (median)")
    ax2.set(xscale="log", xlabel="drops in the batch", ylabel="s per drop", ylim=(0, None))
    ax2.legend(fontsize=8)
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "bench_campaign.png", dpi=120)
    plt.close(fig)


def streaming() -> tuple[dict, list[dict]]:
    t0 = time.perf_counter()
    sim = pj.simulate_drop("cds", "tactical", seed=7, duration="short", jamming=[(34.0, 44.0)])
    print(f"simulated in {time.perf_counter() - t0:.1f} s")
    drop = sim.drop
    replays, all_lat, first = [], [], None
    for r in range(REPEATS):
        est = rt.RealtimeEstimator.from_drop(drop, chunk_s=CHUNK_S)
        imu, gps = rt.replay_inputs(drop, est)
        outs = rt.replay(est, imu, gps)
        lat = np.array([o.latency_s for o in outs])
        if r == 0:
            first = float(lat[0])
            lat = lat[1:]  # the compiling chunk
        replays.append(float(np.median(lat)))
        all_lat.append(lat)
    lat = np.concatenate(all_lat)
    n_samples = est.chunk_len

    # The compiled step alone on one full chunk (no host padding or copy back).
    t_start = float(imu.t[est.start_index])
    chunk, fixes = next(rt.chunks_by_time(imu, gps, t_start, est.chunk_len))
    state = est.filter_state
    padded = pj.ImuChunk(chunk.t, chunk.dtheta_b, chunk.dv_b, np.ones(n_samples, bool))
    m = est.max_fixes
    # The shapes the estimator passes: per-axis (M, 3) sigmas.
    nan1, nan3 = np.full(m, np.nan), np.full((m, 3), np.nan)
    empty = pj.GpsFixes(nan1, nan1, nan1, nan1, nan3, nan3, nan3)
    compiled_in_replays = rt.realtime_compilations()
    padded = padded._replace(t=padded.t - padded.t[0] + float(state.nav.t) + 0.005)
    step_jit = jax.jit(pj.filter_step)  # the estimator's own step, compiled once here
    step_jit(state, padded, empty)
    step_only = median_time(lambda: step_jit(state, padded, empty), repeats=20)

    table = {
        "chunk_s": CHUNK_S,
        "samples_per_chunk": n_samples,
        "fix_slots_per_chunk": m,
        "replays": REPEATS,
        "chunks_timed": int(lat.size),
        "first_chunk_s": first,
        "median_s": float(np.median(lat)),
        "p95_s": float(np.percentile(lat, 95)),
        "max_s": float(lat.max()),
        "median_of_replay_medians_s": statistics.median(replays),
        "compiled_step_only_s": step_only,
        "compilations_in_replays": compiled_in_replays,
        "compilations_total": rt.realtime_compilations(),
    }
    print("\nstreaming latency per 1 s chunk (200 Hz), ms")
    for k in ("first_chunk_s", "median_s", "p95_s", "max_s", "compiled_step_only_s"):
        print(f"  {k:28s} {table[k] * 1e3:9.2f}")
    med = table["median_of_replay_medians_s"]
    targets = [
        target("streaming median latency per 1 s chunk", med * 1e3, 20.0, "ms", True),
        target("streaming real-time factor", CHUNK_S / med, 50.0, "x", False),
        target("streaming compilations", float(rt.realtime_compilations()), 1.0, "count", True),
    ]
    return table, targets


def _tree_rss_bytes(pid: int) -> int:
    """Resident memory of a process and all its descendants (Linux ``/proc``; 0 when gone)."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return total


def run_cli(argv: list[str], env: dict) -> dict:
    """One ``pdpas`` command in a fresh process: wall and CPU seconds (the process and its
    output workers) and the peak resident memory of the whole process tree, sampled every
    0.1 s."""
    import subprocess
    import threading

    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "pdpas_jax.app", *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    peak = [0]

    def sample():
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss_bytes(proc.pid))
            time.sleep(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    out, _ = proc.communicate()
    wall = time.perf_counter() - t0
    sampler.join()
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f"pdpas {argv[0]} failed ({proc.returncode}):\n{out[-3000:]}")
    return {"wall_s": wall, "cpu_s": cpu, "peak_rss_gb": peak[0] / 1e9, "log_tail": out[-1500:]}


def cli_campaign(n: int) -> tuple[dict, list[dict]]:
    """``pdpas campaign`` of the n ten-minute drop folders as a user runs it, in fresh
    processes: minimal outputs with an empty compilation cache, then minimal and full outputs
    with the cache it filled (the drops' batches are the default ``--batch-size``)."""
    folders = [str(f) for f in campaign_folders(n)]  # not loaded here: the command loads them
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, PDPAS_CACHE_DIR=str(Path(tmp) / "cache"))
        env["PYTHONPATH"] = str(Path(__file__).resolve().parent.parent)
        for label, outputs in (
            ("minimal, empty cache", "minimal"),
            ("minimal, warm cache", "minimal"),
            ("full, warm cache", "full"),
        ):
            out = Path(tmp) / label.replace(", ", "-").replace(" ", "_")
            argv = ["campaign", *folders, "--out", str(out), "--outputs", outputs]
            rows[label] = r = run_cli(argv, env)
            print(
                f"  pdpas campaign of {n} ten-minute drops, {label}: {r['wall_s']:.1f} s wall, "
                f"{r['cpu_s']:.1f} CPU s, peak {r['peak_rss_gb']:.2f} GB",
                flush=True,
            )
            shutil.rmtree(out)
    table = {"drops": n, "runs": rows, "load_average_end": list(os.getloadavg())}
    tag = f"{n} drops of 10 min at 200 Hz" if n != 100 else "100 drops of 10 min at 200 Hz"
    m, f = rows["minimal, warm cache"], rows["full, warm cache"]
    targets = [
        target(
            f"pdpas campaign, {tag}, minimal outputs, warm cache", m["wall_s"], TARGET_S, "s", True
        ),
        target(
            f"pdpas campaign, {tag}, minimal outputs, empty cache",
            rows["minimal, empty cache"]["wall_s"],
            TARGET_S,
            "s",
            True,
        ),
        target(
            f"pdpas campaign, {tag}, full outputs, warm cache",
            f["wall_s"],
            FULL_TARGET_S,
            "s",
            True,
        ),
        target(
            f"pdpas campaign, {tag}: peak memory of the process tree",
            max(r["peak_rss_gb"] for r in rows.values()),
            PEAK_TARGET_GB,
            "GB",
            True,
        ),
    ]
    return table, targets


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--drops", type=int, default=100)
    ap.add_argument("--loop-drops", type=int, default=None, help="default: all drops")
    ap.add_argument(
        "--cli",
        type=int,
        default=None,
        metavar="N",
        help="only `pdpas campaign` of N ten-minute drops in fresh processes (minimal outputs "
        "with an empty then a warm cache, full outputs warm); writes bench_campaign_cli.json",
    )
    args = ap.parse_args()
    if args.cli is not None:
        table, targets = cli_campaign(args.cli)
        # bench_campaign_cli.json: the in-process parts' bench_campaign.json stays as it was
        write_results(
            str(Path(__file__).with_name("bench_campaign_cli.py")), targets, cli_campaign=table
        )
        return
    table, targets = streaming()
    short, short_targets = short_campaign()
    if args.drops == 0:  # the streaming and short-drop parts only
        camp = {"not_run": "--drops 0: the ten-minute campaign was not run"}
        camp_targets = not_run(camp["not_run"])
    else:
        drops = campaign_drops(args.drops)
        camp, camp_targets = campaign(drops, args.loop_drops or args.drops)
    write_results(
        __file__,
        camp_targets + short_targets + targets,
        campaign=camp,
        short_campaign=short,
        streaming=table,
    )


if __name__ == "__main__":
    main()
