"""The ``pdpas`` commands as a user runs them: fresh processes, first with an empty compilation
cache, then with the cache the first run left (issue 14, "speed as users feel it").

Commands: ``pdpas process`` (best method) of a simulated short CDS drop at 200 Hz (tactical IMU,
seed 0: the drop ``pdpas demo`` simulates), ``pdpas process --compare``, ``pdpas demo`` and a
campaign of three short drops. Every command starts from its own empty cache folder (a new
user), then runs ``--warm`` more times on it. Recorded per run: wall time, CPU time of the child
(user + system; on a shared machine the wall time also counts waiting for a core), the step
timings the command prints, and the compilation statistics the cache module collects
(``PDPAS_COMPILE_STATS``: programs compiled or loaded, cache hits, seconds of tracing, lowering
and XLA compilation, per program; the stored executables' load and compile seconds, per
program). The children write and read their bytecode (``PYTHONDONTWRITEBYTECODE`` is dropped
for them), as an installed package does. The Euler-IC re-fit step is read from the run's
summary.json (0.1 ms; the printed log rounds to 10 ms).

Run: ``python experiments/bench_cli.py`` (``--quick``: process and --compare only, one warm
run). Writes ``experiments/results/bench_cli.json``. With ``--against TREE [--rounds N]``
(TREE: another checkout, e.g. ``git archive main``), warm ``process`` and ``--compare`` of
this checkout and of TREE alternately, N rounds (``bench_cli_ab.json``): on a shared machine
the only fair before/after.
"""

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import print_table, target, write_results  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
STEP = re.compile(r"^\s+(\S.*?)\s{2,}(\d+\.\d+) s\s*$")
REFITS = re.compile(r"Euler-IC re-fits \((\d+)\)")
REFIT_PROGRAMS = "paper: re-fit programs loaded or compiled"


def pdpas_command() -> list[str]:
    """The console script next to this interpreter, else the same entry point through -c."""
    script = Path(sys.executable).with_name("pdpas")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from pdpas_jax.app import main; sys.exit(main())"]


def run_cli(args: list[str], cache: Path | None, stats_file: Path, tree: Path = REPO) -> dict:
    """One fresh ``pdpas`` process of the package in ``tree``; wall and CPU seconds, printed
    steps, compile statistics."""
    env = {**os.environ, "PYTHONPATH": str(tree), "PDPAS_COMPILE_STATS": str(stats_file)}
    # An installed package has its bytecode (.pyc): without it every process compiles the
    # package's ~100 modules from source again (~0.3 s CPU), a cost no user pays.
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PDPAS_CACHE_DIR"] = str(cache) if cache is not None else "off"
    stats_file.unlink(missing_ok=True)
    load = os.getloadavg()  # the machine's load when the run starts (1, 5, 15 min)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(
        [*pdpas_command(), *args], capture_output=True, text=True, env=env, timeout=1800,
        cwd=tree,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if p.returncode not in (0,):
        raise RuntimeError(f"pdpas {' '.join(args)} exited {p.returncode}:\n{p.stderr[-3000:]}")
    steps = []
    refits = None
    programs_s = None
    for line in p.stdout.splitlines():
        m = STEP.match(line)
        if m:
            steps.append({"step": m.group(1).strip(), "seconds": float(m.group(2))})
            if m.group(1).strip() == REFIT_PROGRAMS:
                programs_s = float(m.group(2))
            r = REFITS.search(line)
            if r:
                n = int(r.group(1))
                refits = {
                    "count": n,
                    "total_s": float(m.group(2)),
                    "per_fit_s": float(m.group(2)) / n,
                }
    if refits is not None:
        # the re-fit programs' one-time loading in this process (its own step in the log)
        refits["programs_s"] = programs_s
        refits["per_fit_with_programs_s"] = (refits["total_s"] + (programs_s or 0.0)) / n
    stats = json.loads(stats_file.read_text()) if stats_file.exists() else {}
    top = sorted(stats.get("per_program", {}).items(), key=lambda kv: -kv[1][1])[:8]
    retraced = {k: v for k, v in stats.get("per_trace", {}).items() if v[0] > 1}
    slow_lower = sorted(stats.get("per_lower", {}).items(), key=lambda kv: -kv[1][1])[:8]
    slow_trace = sorted(stats.get("per_trace", {}).items(), key=lambda kv: -kv[1][1])[:8]
    return {
        "load_average_before": load,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps": steps,
        "euler_refits": refits,
        "compile": {k: v for k, v in stats.items() if not k.startswith("per_")},
        "slowest_programs": [{"program": k, "count": v[0], "seconds": v[1]} for k, v in top],
        "slowest_lowerings": [
            {"program": k, "count": v[0], "seconds": v[1]} for k, v in slow_lower
        ],
        "slowest_traces": [{"function": k, "count": v[0], "seconds": v[1]} for k, v in slow_trace],
        "retraced_functions": dict(sorted(retraced.items(), key=lambda kv: -kv[1][0])[:15]),
        # stored executables: [loads, load s, compilations, compile s] per program (wall)
        "executables": stats.get("per_executable", {}),
        "stderr_tail": p.stderr[-500:] if p.stderr.strip() else "",
    }


def steps_cpu(out: Path) -> list[dict]:
    """The steps with their CPU seconds from the run's summary.json (process and demo)."""
    for path in (out / "summary.json", *sorted(out.glob("*/summary.json"))):
        if path.exists():
            try:
                return json.loads(path.read_text()).get("steps", [])
            except ValueError:
                return []
    return []


def _refits_from_summary(r: dict) -> None:
    """The re-fit step's seconds from summary.json (0.1 ms; the printed log rounds to 10 ms),
    where the run wrote them."""
    refits = r["euler_refits"]
    exact = {s["step"]: s["seconds"] for s in r["steps_cpu"] if "seconds" in s}
    if refits is None:
        return
    total = next((v for k, v in exact.items() if REFITS.search(k)), None)
    if total is None:
        return
    n = refits["count"]
    programs = exact.get(REFIT_PROGRAMS, refits["programs_s"])
    refits.update(total_s=total, per_fit_s=total / n, programs_s=programs,
                  per_fit_with_programs_s=(total + (programs or 0.0)) / n)  # fmt: skip


def simulate(work: Path, name: str, scenario: str, seed: int, cache: Path) -> Path:
    out = work / name
    if not (out / "drop.toml").exists():
        args = ["simulate", "--scenario", scenario, "--seed", str(seed), "--duration", "short"]
        args += ["--rate-hz", "200", "--out", str(out), "--overwrite"]
        run_cli(args, cache, work / "sim-stats.json")
    return out


def bench(name: str, args: list[str], work: Path, warm: int) -> dict:
    """First run on an empty cache, then ``warm`` runs on the same cache."""
    cache = work / f"cache-{name}"
    shutil.rmtree(cache, ignore_errors=True)
    runs = []
    for i in range(1 + warm):
        out = work / f"out-{name}-{i}"
        shutil.rmtree(out, ignore_errors=True)
        r = run_cli([*args, "--out", str(out)], cache, work / f"stats-{name}.json")
        r["cache"] = "empty" if i == 0 else "warm"
        r["steps_cpu"] = steps_cpu(out)
        _refits_from_summary(r)
        runs.append(r)
        c = r["compile"]
        print(
            f"{name:10s} {r['cache']:5s}  wall {r['wall_s']:6.1f} s  cpu {r['cpu_s']:6.1f} s  "
            f"programs {c.get('programs', 0):4d} hits {c.get('hits', 0):4d}  trace "
            f"{c.get('trace_s', 0):5.1f} s lower {c.get('lower_s', 0):5.1f} s compile/load "
            f"{c.get('compile_s', 0):5.1f} s",
            flush=True,
        )
        cpu = {s["step"]: s.get("cpu_seconds") for s in r["steps_cpu"]}
        for s in r["steps"]:
            c = cpu.get(s["step"])
            c = f"  cpu {c:6.2f} s" if c is not None else ""
            print(f"    {s['step']:<50s} {s['seconds']:7.2f} s{c}")
    warm_runs = runs[1:]
    med = lambda key: statistics.median(r[key] for r in warm_runs) if warm_runs else None  # noqa: E731
    return {
        "command": ["pdpas", *args],
        "first_wall_s": runs[0]["wall_s"],
        "first_cpu_s": runs[0]["cpu_s"],
        "warm_wall_s": med("wall_s"),
        "warm_cpu_s": med("cpu_s"),
        "runs": runs,
    }


def report(results: dict) -> None:
    """Table, targets and the JSON of the commands measured so far."""
    rows = []
    for name, r in results.items():
        for run in r["runs"]:
            c = run["compile"]
            rows.append(
                dict(
                    command=name,
                    cache=run["cache"],
                    wall_s=run["wall_s"],
                    cpu_s=run["cpu_s"],
                    programs=c.get("programs"),
                    hits=c.get("hits"),
                    traces=c.get("traces"),
                    trace_s=c.get("trace_s"),
                    lower_s=c.get("lower_s"),
                    compile_s=c.get("compile_s"),
                )
            )
    print()
    print_table(rows, list(rows[0]))
    goals = [  # (command, key, goal s, label); wall time, then the same in CPU time
        ("process", "first_wall_s", 12, "process (best), first run, wall"),
        ("process", "warm_wall_s", 3, "process (best), warm cache, wall"),
        ("compare", "warm_wall_s", 5, "process --compare, warm cache, wall"),
        ("demo", "warm_wall_s", 15, "demo, warm cache, wall"),
        ("process", "first_cpu_s", 12, "process (best), first run, CPU"),
        ("process", "warm_cpu_s", 3, "process (best), warm cache, CPU"),
        ("compare", "warm_cpu_s", 5, "process --compare, warm cache, CPU"),
        ("demo", "warm_cpu_s", 15, "demo, warm cache, CPU"),
    ]
    targets = [
        target(label, results[cmd][key], goal, "s", True)
        for cmd, key, goal, label in goals
        if cmd in results and results[cmd][key] is not None
    ]
    refits = [
        run["euler_refits"]["per_fit_s"]
        for name in ("compare", "demo")
        if name in results
        for run in results[name]["runs"][1:]
        if run["euler_refits"]
    ]
    if refits:
        label = "Euler-IC re-fit in the CLI log, warm (mean per fit, incl. its mechanization)"
        targets.append(target(label, max(refits) * 1e3, 50, "ms", True))
    with_programs = [
        run["euler_refits"]["per_fit_with_programs_s"]
        for name in ("compare", "demo")
        if name in results
        for run in results[name]["runs"][1:]
        if run["euler_refits"] and run["euler_refits"].get("programs_s") is not None
    ]
    if with_programs:
        label = "Euler-IC re-fit, warm, with the process's one-time program loading shared out"
        targets.append(target(label, max(with_programs) * 1e3, 50, "ms", True))
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    from importlib.metadata import version

    write_results(
        __file__, targets, load_average_at_start=LOAD_AT_START, load_average_at_end=load,
        # ml_dtypes 0.7.0 costs every process ~1 s CPU at import (pyproject pins < 0.7)
        versions={p: version(p) for p in ("jax", "jaxlib", "ml_dtypes", "numpy")},
        commands=results, rows=rows,
    )  # fmt: skip


LOAD_AT_START = os.getloadavg() if hasattr(os, "getloadavg") else None


def compare_trees(against: Path, rounds: int, work: Path, drop: Path, label: str = "") -> None:
    """``--against TREE``: warm ``pdpas process`` and ``--compare`` of this checkout and of
    TREE (another checkout of the package, e.g. ``git archive main``), alternately, ``rounds``
    times each after one warming run per tree and command, so that both see the same load
    (on a shared machine the load changes the CPU time too: OpenBLAS threads spin); results
    in ``bench_cli_ab.json``."""
    trees = {"against": against.resolve(), "this": REPO}
    commands = {"process": ["process", str(drop)], "compare": ["process", str(drop), "--compare"]}
    runs: dict = {cmd: {k: [] for k in trees} for cmd in commands}
    for cmd, a in commands.items():
        for k in range(rounds + 1):
            for key, tree in trees.items():
                cache = work / f"cache-ab-{key}"
                out = work / f"out-ab-{key}"
                shutil.rmtree(out, ignore_errors=True)
                r = run_cli([*a, "--out", str(out)], cache, work / "stats-ab.json", tree)
                if k == 0:
                    continue  # fills the tree's cache (a first run after an edit compiles)
                runs[cmd][key].append({n: r[n] for n in ("load_average_before", "wall_s", "cpu_s")})
                print(f"  {cmd:8s} round {k} {key:8s} wall {r['wall_s']:6.2f} s  cpu "
                      f"{r['cpu_s']:6.2f} s  load {r['load_average_before'][0]:.2f}", flush=True)
    targets, summary = [], {}
    goal = {"process": 3, "compare": 5}
    for cmd in commands:
        med = {
            key: {m: statistics.median(r[m] for r in runs[cmd][key]) for m in ("wall_s", "cpu_s")}
            for key in trees
        }
        summary[cmd] = med
        for key, who in (("this", "this checkout"), ("against", against.name)):
            for m in ("wall_s", "cpu_s"):
                name = f"{cmd} warm, {m[:-2]} (median of {rounds} rounds), {who}"
                targets.append(target(name, med[key][m], goal[cmd], "s", True))
    blas = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    write_results(f"bench_cli_ab{'_' + label if label else ''}.py", targets, summary=summary,
                  runs=runs, against=str(against), load_average_at_start=LOAD_AT_START,
                  blas_threads_environment=blas)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: temp)")
    ap.add_argument("--warm", type=int, default=2, help="warm-cache runs per command")
    ap.add_argument("--quick", action="store_true", help="process and --compare only")
    ap.add_argument("--against", type=Path, help="another checkout: warm runs of both, alternately")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of --against")
    ap.add_argument("--label", default="", help="suffix of --against's results file")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="pdpas-bench-cli-"))
    work.mkdir(parents=True, exist_ok=True)
    setup_cache = work / "cache-setup"  # simulation is not measured: its own cache
    drop = simulate(work, "cds-short-0", "cds", 0, setup_cache)
    if args.against:
        compare_trees(args.against, args.rounds, work, drop, args.label)
        return
    commands = {
        "process": ["process", str(drop)],
        "compare": ["process", str(drop), "--compare"],
    }
    if not args.quick:
        commands["demo"] = ["demo"]
        drops = [drop] + [
            simulate(work, f"{sc}-short-{seed}", sc, seed, setup_cache)
            for sc, seed in (("cds", 1), ("personnel", 2))
        ]
        commands["campaign"] = ["campaign", *map(str, drops)]
    results = {}
    for name, a in commands.items():
        results[name] = bench(name, a, work, args.warm)
        report(results)  # after every command: a stopped run keeps what it measured


if __name__ == "__main__":
    main()
