"""Write time of one drop's full outputs (`pdpas_jax.app.write_outputs`), as `pdpas process` does.

Two drops, simulated and processed once, the `ProcessResult` cached (pickle) in
``experiments/.cache/bench-outputs`` so that the timed part is the writing alone:

* ``cds-short``: a short CDS drop (tactical IMU, 200 Hz), processed with both methods
  (``--compare``: two trajectories, two uncertainty figures);
* ``guided-10min``: a guided-parafoil drop released from 2,650 m (about 10 minutes, ~120,000
  IMU samples; the drops of ``bench_campaign.py``), processed with the best method.

Each drop's outputs are written ``REPEATS`` times into a fresh folder after one untimed write
(the first write includes Matplotlib's import, font cache and the first figure of each layout);
the targets are the medians. The first write is also timed in a fresh process of its own (what
one ``pdpas process`` pays: the result unpickled, then one write; reported as "fresh process").
It is timed once more in a fresh process with the figure worker ``pdpas process`` forks as it
starts (``_figure_workers``: forked 1 s before the write, the time the command's load and filter
give it), the worker's CPU counted apart. The campaign's ``--outputs minimal``
(`pdpas_jax.app._campaign.write_minimal_outputs`: the contract's files only) is timed the same
way. Both the wall time and the CPU time of the process (``time.process_time``, all its
threads) are recorded: on a shared machine the wall time also measures the other load, the CPU
time far less (the writing is single-threaded, so on an idle core the two agree); the load
average is recorded. The ``figures and range outputs`` step (logged by `write_outputs`) and the
sizes of the written files are recorded.

Run: ``nice -n 5 python experiments/bench_outputs.py [--label NAME]`` (writes
``experiments/results/bench_outputs.json``, or ``bench_outputs_NAME.json``). With
``--against TREE [--rounds N]`` (TREE: another checkout, e.g. ``git archive main``), the full
writes of this checkout and of TREE are timed alternately in child processes, N rounds, so
that both see the same load (``bench_outputs_ab.json``).
"""

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import target, write_results  # noqa: E402

import pdpas_jax as pj  # noqa: E402
from pdpas_jax.app import (  # noqa: E402
    StepLog,
    process_drop,
    write_minimal_outputs,
    write_outputs,
)

REPEATS = 3
TARGET_S = 1.0
CACHE = Path(__file__).resolve().parent / ".cache" / "bench-outputs"
DROPS = {  # name -> (simulate_drop arguments, methods, primary)
    "cds-short": (
        dict(scenario="cds", imu="tactical", seed=7, duration="short"),
        ("paper", "best"),
    ),
    "guided-10min": (
        dict(scenario="guided", imu="tactical", seed=0, duration="short", drop_agl_m=2650.0),
        ("best",),
    ),
}


def processed(name: str):
    """The cached `ProcessResult` of drop ``name`` (simulated and processed on first use)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"{name}.pkl"
    if path.is_file():
        return pickle.loads(path.read_bytes())
    kwargs, methods = DROPS[name]
    t0 = time.perf_counter()
    sim = pj.simulate_drop(**kwargs)
    result = process_drop(sim.drop, methods, log=StepLog(None))
    print(f"  simulated and processed {name} in {time.perf_counter() - t0:.0f} s", flush=True)
    path.write_bytes(pickle.dumps(result))
    return result


def _write(result, out: Path, outputs: str) -> tuple[float, float, float]:
    """(wall s, CPU s, figures step s) of one write of ``outputs`` into ``out``."""
    log = StepLog(None)
    c0, t0 = time.process_time(), time.perf_counter()
    if outputs == "full":
        write_outputs(result, out, "best", log)
    else:
        write_minimal_outputs(result, out, "best")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = ("figures", "figures and range outputs")  # the step's name before and now
    return wall, cpu, next((s["seconds"] for s in log.steps if s["step"] in steps), 0.0)


def fresh_process(name: str, outputs: str, warm: bool | str = False) -> dict:
    """One write in a new Python process (``--child``): what one ``pdpas process`` pays;
    ``warm``: after `warm_figures` (timed apart), what it pays when the figures were warmed
    while the drop computed; ``"worker"``: with the figure worker `pdpas process` forks as it
    starts (`_figure_workers`), forked `WORKER_HEAD_S` before the write (the time a warm
    ``pdpas process`` of the short drop takes from its start to the figures: import, load,
    filter), its CPU counted apart."""
    mode = warm if isinstance(warm, str) else ("warm" if warm else "cold")
    cmd = [sys.executable, __file__, "--child", name, outputs, mode]
    line = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1]
    return json.loads(line)


#: s from the figure worker's fork to the write (bench_cli: a warm pdpas process of the short
#: CDS drop reaches its figures ~1.0 s after the fork: the rest of the imports, the load, the
#: initial conditions and the filter)
WORKER_HEAD_S = 1.0


def _child(name: str, outputs: str, warm: str) -> None:
    if warm == "worker":
        import resource

        from pdpas_jax.app import figure_workers

        t_fork = time.perf_counter()
        with figure_workers(1) as workers:  # forked before JAX starts, as pdpas does
            assert workers is not None, "no figure worker forked"
            result = processed(name)
            time.sleep(max(0.0, WORKER_HEAD_S - (time.perf_counter() - t_fork)))
            with tempfile.TemporaryDirectory() as tmp:
                wall, cpu, fig = _write(result, Path(tmp) / "out", outputs)
        # the worker has ended and been reaped: its CPU is in RUSAGE_CHILDREN
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        row = {"worker_cpu_s": ru.ru_utime + ru.ru_stime}
        print(json.dumps({"wall_s": wall, "cpu_s": cpu, "figures_s": fig, **row}))
        return
    result = processed(name)
    row = {}
    if warm == "warm":
        from pdpas_jax.app import warm_figures

        c0, t0 = time.process_time(), time.perf_counter()
        warm_figures()
        row = {"warm_wall_s": time.perf_counter() - t0, "warm_cpu_s": time.process_time() - c0}
    with tempfile.TemporaryDirectory() as tmp:
        wall, cpu, fig = _write(result, Path(tmp) / "out", outputs)
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "figures_s": fig, **row}))


def _child_writes() -> None:
    """``--child-writes``: one untimed and `REPEATS` timed full writes of each drop, in this
    process (whatever ``pdpas_jax`` its ``PYTHONPATH`` finds); medians printed as JSON."""
    out = {"pdpas_jax": pj.__file__}
    for name in DROPS:
        result = processed(name)
        with tempfile.TemporaryDirectory() as tmp:
            runs = [_write(result, Path(tmp) / f"run{k}", "full") for k in range(REPEATS + 1)]
        out[name] = {
            "first_cpu_s": runs[0][1],
            "median_cpu_s": statistics.median(r[1] for r in runs[1:]),
            "median_s": statistics.median(r[0] for r in runs[1:]),
        }
    print(json.dumps(out))


def compare_trees(against: Path, rounds: int) -> None:
    """``--against TREE``: this checkout's writes and TREE's (another checkout of the package,
    e.g. main's) timed alternately, ``rounds`` times each, so that both see the same load
    (on a shared machine the load changes the CPU time too); results in
    ``bench_outputs_ab.json``."""
    here = Path(__file__).resolve().parent.parent
    runs: dict[str, list] = {"this": [], "against": []}
    for k in range(rounds):
        for key, tree in (("against", against.resolve()), ("this", here)):
            env = {**os.environ, "PYTHONPATH": str(tree)}
            cmd = [sys.executable, __file__, "--child-writes"]
            proc = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
            row = json.loads(proc.stdout.splitlines()[-1])
            row["load_1min"] = os.getloadavg()[0]
            runs[key].append(row)
            print(f"  round {k + 1} {key} ({row['pdpas_jax']}): " + ", ".join(
                f"{n} CPU {row[n]['median_cpu_s']:.2f} s" for n in DROPS), flush=True)  # fmt: skip
    targets = []
    summary = {}
    for name in DROPS:
        this = statistics.median(r[name]["median_cpu_s"] for r in runs["this"])
        base = statistics.median(r[name]["median_cpu_s"] for r in runs["against"])
        summary[name] = {"this_cpu_s": this, "against_cpu_s": base, "ratio": this / base}
        targets.append(target(f"write_outputs {name}, CPU (median of rounds)", this, TARGET_S,
                              "s", True))  # fmt: skip
        targets.append(target(f"write_outputs {name}, CPU of {against.name} (same rounds)",
                              base, TARGET_S, "s", True))  # fmt: skip
    write_results("bench_outputs_ab.py", targets, summary=summary, runs=runs,
                  against=str(against))  # fmt: skip


def time_writes(name: str, result) -> dict:
    row = {"drop": name, "rows": len(result.frames["best"]), "methods": list(result.frames)}
    for outputs in ("full", "minimal"):
        fresh = fresh_process(name, outputs)
        times, cpu, figures_s = [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(REPEATS + 1):
                out = Path(tmp) / f"run{k}"
                w, c, f = _write(result, out, outputs)
                times.append(w)
                cpu.append(c)
                figures_s.append(f)
            sizes = {p.name: p.stat().st_size for p in sorted(out.iterdir()) if p.is_file()}
        print(
            f"  {name} {outputs}: {row['rows']} rows, fresh process {fresh['wall_s']:.2f} s "
            f"(CPU {fresh['cpu_s']:.2f}); in process wall {', '.join(f'{t:.2f}' for t in times)}"
            f" s, CPU {', '.join(f'{t:.2f}' for t in cpu)} s",
            flush=True,
        )
        key = "" if outputs == "full" else "minimal_"
        row.update(
            {
                f"{key}fresh_process_s": fresh["wall_s"],
                f"{key}fresh_process_cpu_s": fresh["cpu_s"],
                f"{key}first_s": times[0],
                f"{key}median_s": statistics.median(times[1:]),
                f"{key}runs_s": times[1:],
                f"{key}first_cpu_s": cpu[0],
                f"{key}median_cpu_s": statistics.median(cpu[1:]),
                f"{key}runs_cpu_s": cpu[1:],
                f"{key}files": sizes,
            }
        )
        if outputs == "full":
            row["figures_median_s"] = statistics.median(figures_s[1:])
            row["figures_fresh_process_s"] = fresh["figures_s"]
            warmed = fresh_process(name, outputs, warm=True)
            print(
                f"  {name} {outputs}: fresh process after warm_figures (CPU "
                f"{warmed['warm_cpu_s']:.2f} s, wall {warmed['warm_wall_s']:.2f}): "
                f"{warmed['wall_s']:.2f} s (CPU {warmed['cpu_s']:.2f})",
                flush=True,
            )
            row.update(
                {
                    "warmed_fresh_process_s": warmed["wall_s"],
                    "warmed_fresh_process_cpu_s": warmed["cpu_s"],
                    "warm_figures_s": warmed["warm_wall_s"],
                    "warm_figures_cpu_s": warmed["warm_cpu_s"],
                }
            )
            worker = fresh_process(name, outputs, warm="worker")
            print(
                f"  {name} {outputs}: fresh process with the figure worker: {worker['wall_s']:.2f}"
                f" s (CPU {worker['cpu_s']:.2f} here, {worker['worker_cpu_s']:.2f} in the "
                "worker, its warm-up included)",
                flush=True,
            )
            row.update(
                {
                    "worker_fresh_process_s": worker["wall_s"],
                    "worker_fresh_process_cpu_s": worker["cpu_s"],
                    "worker_cpu_s": worker["worker_cpu_s"],
                    "worker_figures_s": worker["figures_s"],
                }
            )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--label", help="suffix of the results file (e.g. before)")
    ap.add_argument("--drops", nargs="*", default=list(DROPS), choices=list(DROPS))
    ap.add_argument("--child", nargs=3, metavar=("DROP", "OUTPUTS", "WARM"), help=argparse.SUPPRESS)
    ap.add_argument("--child-writes", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--against", type=Path, help="another checkout: time both, alternately")
    ap.add_argument("--rounds", type=int, default=3, help="rounds of --against")
    args = ap.parse_args()
    if args.child:
        _child(*args.child)
        return
    if args.child_writes:
        _child_writes()
        return
    if args.against:
        compare_trees(args.against, args.rounds)
        return
    load_start = os.getloadavg()
    rows = [time_writes(name, processed(name)) for name in args.drops]
    targets = []
    for r in rows:
        what = f"write_outputs {r['drop']} ({r['rows']} rows)"
        targets.append(target(f"{what}, CPU", r["median_cpu_s"], TARGET_S, "s", True))
        targets.append(target(f"{what}, wall", r["median_s"], TARGET_S, "s", True))
        fresh = f"{what}, fresh process"
        targets.append(target(f"{fresh}, CPU", r["fresh_process_cpu_s"], TARGET_S, "s", True))
        targets.append(target(f"{fresh}, wall", r["fresh_process_s"], TARGET_S, "s", True))
        warmed = f"{what}, fresh process after warm_figures"
        targets.append(
            target(f"{warmed}, CPU", r["warmed_fresh_process_cpu_s"], TARGET_S, "s", True)
        )
        targets.append(target(f"{warmed}, wall", r["warmed_fresh_process_s"], TARGET_S, "s", True))
        worker = f"{what}, fresh process with the figure worker (as pdpas process)"
        targets.append(target(f"{worker}, wall", r["worker_fresh_process_s"], TARGET_S, "s", True))
    script = __file__ if not args.label else f"bench_outputs_{args.label}.py"
    write_results(
        script,
        targets,
        rows=rows,
        load_average={"start": load_start, "end": os.getloadavg()},
        pdpas_jax=pj.__file__,
    )


if __name__ == "__main__":
    main()
