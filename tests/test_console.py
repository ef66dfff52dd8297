"""The console script's exit (`console_main`): it skips the interpreter's teardown, and must
still give the command's exit status, the whole of its output and the atexit handlers' work."""

import json
import os
import subprocess
import sys


def _pdpas(args, env):
    return subprocess.run(
        [sys.executable, "-m", "pdpas_jax.app", *args],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def test_console_exit_keeps_status_output_and_exit_handlers(tmp_path):
    from pdpas_jax.app._cli import _parser

    env = {**os.environ, "PDPAS_CACHE_DIR": str(tmp_path / "cache")}
    # no command: the help on stdout, status 0, through a pipe
    r = _pdpas([], env)
    assert r.returncode == 0, r.stderr
    assert r.stdout == _parser().format_help()
    # a user error after the cache is set up: status 2, the error on stderr, and the compile
    # statistics an atexit handler writes (benchmarks read them)
    stats = tmp_path / "stats.json"
    env["PDPAS_COMPILE_STATS"] = str(stats)
    r = _pdpas(["process", str(tmp_path / "missing"), "--out", str(tmp_path / "out")], env)
    assert r.returncode == 2
    assert "drop folder not found" in r.stderr
    assert "executables" in json.loads(stats.read_text())
    assert not (tmp_path / "out").exists()


def _loaded_after(imports: str, prefixes: tuple[str, ...]) -> list[str]:
    """The modules starting with one of ``prefixes`` that a fresh interpreter has loaded
    after running ``imports``."""
    found = f"sorted(m for m in sys.modules if m.startswith({prefixes!r}))"
    code = f"import json, sys; {imports}; print(json.dumps({found}))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_process_path_imports_no_simulator_or_scipy_signal():
    # `pdpas process` imports the pipeline and the best method; the simulator (scipy.interpolate,
    # scipy.signal) and scipy.signal cost ~0.8 s of every run's start and none of it is used there
    imports = "import pdpas_jax.app._cli, pdpas_jax.app._pipeline, pdpas_jax.app._best"
    assert _loaded_after(imports, ("scipy.signal", "scipy.interpolate", "pdpas_jax._sim")) == []


def test_help_and_usage_errors_import_neither_jax_nor_pandas():
    # the package's names are imported on first use: `pdpas --help`, a usage error and a bare
    # `import pdpas_jax` pay milliseconds, not JAX's and pandas' ~0.9 s
    imports = "import pdpas_jax; from pdpas_jax.app._cli import _parser; _parser()"
    assert _loaded_after(imports, ("jax", "pandas", "matplotlib", "scipy")) == []


def test_every_public_name_resolves():
    import pdpas_jax as pj

    names = set(pj._LAZY) | set(pj._SIM_NAMES)
    assert len(pj._LAZY) >= 100 and {"strapdown", "load_drop", "ekf_filter"} <= names
    assert names <= set(dir(pj))
    for name in sorted(names):
        assert getattr(pj, name) is not None, name
    from pdpas_jax._core import earth

    assert pj.geodetic_to_ned is earth.geodetic_to_ned  # the same object, not a copy


def test_second_process_prefetches_the_programs_of_the_first(tmp_path):
    # the first `pdpas process` of a drop writes its manifest; the second loads the same
    # executables in the background (prefetch), compiles nothing, and writes the same solution
    import pandas as pd

    from pdpas_jax import simulate_drop

    simulate_drop("cds", "tactical", seed=11, duration="short").write(tmp_path / "drop")
    env = {**os.environ}  # conftest's PDPAS_CACHE_DIR: the run's shared cache
    runs = []
    for k in range(2):
        env["PDPAS_COMPILE_STATS"] = str(tmp_path / f"stats{k}.json")
        r = _pdpas(["process", str(tmp_path / "drop"), "--out", str(tmp_path / f"out{k}")], env)
        assert r.returncode == 0, r.stderr
        runs.append(json.loads((tmp_path / f"stats{k}.json").read_text())["executables"])
    assert runs[1]["compiled"] == 0
    assert runs[1]["ahead"] >= runs[1]["loaded"] >= 5
    a, b = (pd.read_parquet(tmp_path / f"out{k}" / "trajectory.parquet") for k in range(2))
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_demo_runs_the_main_job(tmp_path, capsys):
    # the README's quick start: `pdpas demo` simulates the built-in drop, processes it with
    # the paper and best methods and writes the contract's outputs and the report
    from pdpas_jax.app._cli import main

    assert main(["demo", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "demo finished" in text and "report:" in text
    out = tmp_path / "solution"
    assert (out / "trajectory.csv").is_file() and (out / "report.html").is_file()
    summary = json.loads((out / "summary.json").read_text())
    phases = summary["errors"]["best"]["truth"]["phases"]
    # a tactical IMU over a ~30 s outage: the best method stays within metres of the truth
    assert phases["exit_to_gps"]["pos_horiz_m"]["rms"] < 3.0
    assert phases["whole_drop"]["att_deg"]["rms"] < 1.0
